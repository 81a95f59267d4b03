//! The rules between a rig file's values, checked once every table is read (the bounds
//! and why: [`crate::bounds`]). A rule whose values include one refused on its own is
//! skipped: that value is already reported.

use crate::bounds::*;
use crate::load::{Problems, node_cob_ids};
use crate::{LossObject, Rig};

/// Every rule between values, each problem into `p`.
pub(crate) fn cross_checks(rig: &Rig, p: &mut Problems) {
    node_ids(rig, p);
    sync_cob_id(rig, p);
    bus_load(rig, p);
    deadlines(rig, p);
    heartbeats(rig, p);
    required_objects(rig, p);
    quick_stop(rig, p);
    limits(rig, p);
}

const RATE: (&str, &str) = ("", "rate_hz");
const PLANT: (&str, &str) = ("", "plant");
const DRIVE_ID: (&str, &str) = ("drive", "node_id");
const ENCODER_ID: (&str, &str) = ("encoder", "node_id");
const MASTER_ID: (&str, &str) = ("bus", "master_id");

/// The control period of `rig`, ms.
fn period_ms(rig: &Rig) -> f64 {
    1000.0 / rig.rate_hz
}

/// The master, the drive and the encoder have three distinct node ids.
fn node_ids(rig: &Rig, p: &mut Problems) {
    let fix = "the master, the drive and the encoder need three distinct node ids";
    if p.usable(&[DRIVE_ID, ENCODER_ID]) && rig.drive_id == rig.encoder_id {
        let msg = format!(
            "the drive and the encoder both have node id {} ({}, {}): {fix}",
            rig.drive_id,
            p.shown("drive", "node_id", rig.drive_id),
            p.shown("encoder", "node_id", rig.encoder_id),
        );
        p.between(&[ENCODER_ID, DRIVE_ID], msg);
    }
    for (role, key, id) in [
        ("drive", DRIVE_ID, rig.drive_id),
        ("encoder", ENCODER_ID, rig.encoder_id),
    ] {
        if p.usable(&[MASTER_ID, key]) && rig.master_id == id {
            let msg = format!(
                "{} is also the {role}'s node id ({}): {fix}",
                p.shown("bus", "master_id", rig.master_id),
                p.shown(key.0, key.1, id),
            );
            p.between(&[MASTER_ID, key], msg);
        }
    }
}

/// SYNC is on none of the COB-IDs the nodes use: a node would take it for one of its
/// own frames (PDO, EMCY, SDO or heartbeat), and the driver that frame for a SYNC.
fn sync_cob_id(rig: &Rig, p: &mut Problems) {
    const SYNC: (&str, &str) = ("bus", "sync_cob_id");
    if !p.usable(&[SYNC, DRIVE_ID, ENCODER_ID, MASTER_ID]) {
        return;
    }
    let id = rig.sync_cob_id;
    if let Some(what) = node_cob_ids(rig.drive_id, rig.encoder_id, rig.master_id)
        .into_iter()
        .find_map(|(cob, what)| (cob == id).then_some(what))
    {
        p.between(
            &[SYNC, DRIVE_ID, ENCODER_ID, MASTER_ID],
            format!(
                "`[bus] sync_cob_id` = {id:#05x} is the COB-ID of the {what}: choose one no node uses (default 0x080)"
            ),
        );
    }
}

/// The classic CAN bit rates (CiA 301), for a suggestion.
const CAN_BITRATES: [u32; 8] = [
    10_000, 20_000, 50_000, 125_000, 250_000, 500_000, 800_000, 1_000_000,
];

/// The loop's cyclic frames take at most [`MAX_BUS_LOAD_PERCENT`] of the bit rate.
fn bus_load(rig: &Rig, p: &mut Problems) {
    const BITRATE: (&str, &str) = ("bus", "bitrate");
    if !p.usable(&[BITRATE, RATE]) {
        return;
    }
    let load = rig.bus_load_percent(rig.rate_hz);
    if load <= MAX_BUS_LOAD_PERCENT {
        return;
    }
    let bits = rig.cycle_bits();
    let need = f64::from(bits) * rig.rate_hz * 100.0 / MAX_BUS_LOAD_PERCENT;
    let raise = match CAN_BITRATES.iter().find(|&&r| f64::from(r) >= need) {
        Some(r) => format!("raise `bitrate` to {r}, or "),
        None => String::new(),
    };
    let max_rate = MAX_BUS_LOAD_PERCENT / 100.0 * f64::from(rig.bitrate) / f64::from(bits);
    let msg = format!(
        "{} carries the loop's {} frames per cycle (SYNC, drive TPDO1 and TPDO2, encoder TPDO1, drive RPDO1: {bits} bits at most) at {} Hz only at {load:.1} % bus load, more than {MAX_BUS_LOAD_PERCENT} % (the rest is headroom for SDO, EMCY, heartbeats and retransmissions): {raise}lower `rate_hz` to at most {:.0} Hz",
        p.shown("bus", "bitrate", format!("{} bit/s", rig.bitrate)),
        rig.cycle_frames().len(),
        rig.rate_hz,
        max_rate.floor(),
    );
    p.between(&[BITRATE, RATE], msg);
}

/// Why `ms`, a deadline a node enforces on the loop's traffic, is refused at `rig`'s
/// rate (at least [`MIN_NODE_DEADLINE_PERIODS`] periods, at most [`MAX_DEADLINE_MS`]),
/// or `None`. `shown` is the key and value as the message names them.
pub(crate) fn node_deadline(rig: &Rig, shown: &str, ms: u32) -> Option<String> {
    let min = MIN_NODE_DEADLINE_PERIODS * period_ms(rig);
    if f64::from(ms) < min {
        Some(format!(
            "{shown} is shorter than {MIN_NODE_DEADLINE_PERIODS} control periods ({min} ms at `rate_hz` = {} Hz): the loop sends once a period, so the deadline would trip at the least jitter; give at least {} ms",
            rig.rate_hz,
            min.ceil()
        ))
    } else if ms > MAX_DEADLINE_MS {
        Some(format!(
            "{shown} is beyond {MAX_DEADLINE_MS} ms: a command missing that long is an outage, not a control loop, and the drive runs on its last command meanwhile"
        ))
    } else {
        None
    }
}

/// The deadlines against the control period: the drive's RPDO deadline, the
/// missing-TPDO patience, and the drive's consumer heartbeat against the master's.
fn deadlines(rig: &Rig, p: &mut Problems) {
    const RPDO: (&str, &str) = ("drive", "rpdo_timeout_ms");
    const MISSING: (&str, &str) = ("bus", "missing_tpdo_ms");
    if !p.usable(&[RATE]) {
        return;
    }
    let period = period_ms(rig);
    let t = rig.drive_rpdo_timeout_ms;
    if t != 0
        && let Some(m) = node_deadline(rig, &p.shown(RPDO.0, RPDO.1, format!("{t} ms")), t.into())
    {
        p.between(&[RPDO, RATE], m);
    }
    if p.usable(&[MISSING]) {
        let ms = rig.missing_tpdo_ms;
        let shown = p.shown(MISSING.0, MISSING.1, format!("{ms} ms"));
        if f64::from(ms) < period {
            p.between(
                &[MISSING, RATE],
                format!(
                    "{shown} is shorter than one control period ({period} ms at `rate_hz` = {} Hz): a TPDO answers one SYNC a period; give at least {} ms",
                    rig.rate_hz,
                    period.ceil()
                ),
            );
        } else if ms > MAX_DEADLINE_MS {
            p.between(
                &[MISSING],
                format!(
                    "{shown} is beyond {MAX_DEADLINE_MS} ms: an input missing that long is no longer a control loop (a host that stalls for tens of ms needs 100-200 ms)"
                ),
            );
        }
    }
}

/// The master's heartbeat reaches the drive's consumer in time, and a slave's loss is
/// noticed within [`MAX_HEARTBEAT_LOSS_MS`].
fn heartbeats(rig: &Rig, p: &mut Problems) {
    const CONSUMER: (&str, &str) = ("drive", "heartbeat_consumer_ms");
    const MASTER: (&str, &str) = ("bus", "master_heartbeat_ms");
    const PERIODS: (&str, &str) = ("bus", "heartbeat_timeout_periods");
    let master = p.shown(
        MASTER.0,
        MASTER.1,
        format!("{} ms", rig.master_heartbeat_ms),
    );
    if p.usable(&[MASTER]) && u32::from(rig.master_heartbeat_ms) > MAX_DEADLINE_MS {
        p.between(
            &[MASTER],
            format!(
                "{master} is beyond {MAX_DEADLINE_MS} ms: the drive's consumer heartbeat watches it, and a master silent that long is gone"
            ),
        );
    }
    let c = rig.drive_heartbeat_consumer_ms;
    if c != 0 && p.usable(&[MASTER, RATE]) {
        let consumer = p.shown(CONSUMER.0, CONSUMER.1, format!("{c} ms"));
        // The loop sends the master's heartbeat after a cycle's work, so one can come up
        // to a period late.
        let least = f64::from(rig.master_heartbeat_ms) + period_ms(rig);
        if f64::from(c) <= least {
            p.between(
                &[CONSUMER, MASTER, RATE],
                format!(
                    "{consumer} must exceed the master's heartbeat period plus one control period ({master} + {} ms at {} Hz: the loop sends the heartbeat between cycles), else the drive stops on a heartbeat that is on time",
                    period_ms(rig),
                    rig.rate_hz
                ),
            );
        } else if u32::from(c) > MAX_DEADLINE_MS {
            p.between(
                &[CONSUMER],
                format!(
                    "{consumer} is beyond {MAX_DEADLINE_MS} ms: a drive that waits that long for a lost master runs on its last command meanwhile"
                ),
            );
        }
    }
    for (role, table, ms) in [
        ("drive", "drive", rig.drive_heartbeat_ms),
        ("encoder", "encoder", rig.encoder_heartbeat_ms),
    ] {
        let loss = u64::from(ms) * u64::from(rig.heartbeat_timeout_periods);
        if loss > MAX_HEARTBEAT_LOSS_MS && p.usable(&[(table, "heartbeat_ms"), PERIODS]) {
            p.between(
                &[PERIODS, (table, "heartbeat_ms")],
                format!(
                    "the {role}'s heartbeat would be missed for {loss} ms before it is lost ({} x {}), beyond {MAX_HEARTBEAT_LOSS_MS} ms: that is no longer supervision; lower one of them",
                    p.shown(PERIODS.0, PERIODS.1, rig.heartbeat_timeout_periods),
                    p.shown(table, "heartbeat_ms", format!("{ms} ms")),
                ),
            );
        }
    }
}

/// A required communication-loss object is one the rig writes: requiring 0x1400:05 or
/// 0x1016:01 while switching it off with a 0 asks two things at once.
fn required_objects(rig: &Rig, p: &mut Problems) {
    for (o, key, ms) in [
        (
            LossObject::RpdoEventTimer,
            "rpdo_timeout_ms",
            rig.drive_rpdo_timeout_ms,
        ),
        (
            LossObject::ConsumerHeartbeat,
            "heartbeat_consumer_ms",
            rig.drive_heartbeat_consumer_ms,
        ),
    ] {
        if ms == 0 && rig.required.contains(&o) {
            p.between(
                &[("drive", "required"), ("drive", key)],
                format!(
                    "`[drive] required` lists `{}`, but {} switches it off (the object is then not written): set a deadline or drop it from `required`",
                    o.key(),
                    p.shown("drive", key, "0")
                ),
            );
        }
    }
}

/// The quick stop against the motor's top speed (the plant's `omega_max_rad_s` at the
/// motor, rpm): the standstill threshold is a small share of it, and the ramp from it
/// ends within [`MAX_QUICK_STOP_RAMP_MS`].
fn quick_stop(rig: &Rig, p: &mut Problems) {
    const STANDSTILL: (&str, &str) = ("quick_stop", "standstill_rpm");
    const DECEL: (&str, &str) = ("quick_stop", "deceleration_rpm_s");
    if !p.usable(&[PLANT]) {
        return;
    }
    let top = rig.max_motor_rpm();
    let q = rig.quick_stop;
    let most = MAX_STANDSTILL_SHARE * top;
    if f64::from(q.standstill_rpm) > most {
        p.between(
            &[STANDSTILL, PLANT],
            format!(
                "{} is not standstill: at most {:.0} % of the motor's top speed ({top:.0} rpm: the plant's omega_max_rad_s = {} rad/s times the gear ratio {}), {:.0} rpm, or a turning motor counts as at rest",
                p.shown(
                    STANDSTILL.0,
                    STANDSTILL.1,
                    format!("{} rpm", q.standstill_rpm)
                ),
                100.0 * MAX_STANDSTILL_SHARE,
                rig.plant.omega_max_rad_s,
                rig.plant.gear_ratio,
                most.floor()
            ),
        );
    }
    if p.usable(&[DECEL]) && q.ramp_ms(top) > MAX_QUICK_STOP_RAMP_MS {
        p.between(
            &[DECEL, PLANT],
            format!(
                "{} takes {:.0} ms to stop the motor from its top speed ({top:.0} rpm), more than {MAX_QUICK_STOP_RAMP_MS} ms: give at least {:.0} rpm/s",
                p.shown(
                    DECEL.0,
                    DECEL.1,
                    format!("{} rpm/s", q.deceleration_rpm_s)
                ),
                q.ramp_ms(top),
                (top * 1000.0 / MAX_QUICK_STOP_RAMP_MS).ceil()
            ),
        );
    }
}

/// The spring torque limit as a force at the handle, and the encoder against the travel.
fn limits(rig: &Rig, p: &mut Problems) {
    const TAU: (&str, &str) = ("limits", "max_abs_tau_h_nm");
    const TRAVEL: (&str, &str) = ("limits", "handle_travel_m");
    let l = rig.limits;
    let r = rig.plant.winch_radius_m;
    if p.usable(&[TAU, PLANT]) && l.max_abs_tau_h_nm / r > MAX_HANDLE_FORCE_N {
        p.between(
            &[TAU, PLANT],
            format!(
                "{} is {:.0} N at the handle (winch radius {} m), more than a hand may be pressed with ({MAX_HANDLE_FORCE_N} N, ISO/TS 15066 for the hand): at most {:.4} Nm",
                p.shown(TAU.0, TAU.1, format!("{} Nm", l.max_abs_tau_h_nm)),
                l.max_abs_tau_h_nm / r,
                r,
                MAX_HANDLE_FORCE_N * r
            ),
        );
    }
    if !p.usable(&[TRAVEL]) {
        return;
    }
    let most_um = MAX_ENCODER_SHARE_OF_TRAVEL * l.handle_travel_m * 1e6;
    for (key, v) in [
        ("resolution_um", rig.sensors.encoder_resolution_um),
        ("noise_um", rig.sensors.encoder_noise_um),
    ] {
        if p.usable(&[("encoder", key)]) && v > most_um {
            p.between(
                &[("encoder", key), TRAVEL],
                format!(
                    "{} is more than {:.0} % of {} ({most_um} um): the encoder would not measure the hand's motion",
                    p.shown("encoder", key, format!("{v} um")),
                    100.0 * MAX_ENCODER_SHARE_OF_TRAVEL,
                    p.shown(TRAVEL.0, TRAVEL.1, format!("{} m", l.handle_travel_m)),
                ),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use crate::Rig;

    /// The error of the rig file `rig.toml` holding `text`.
    fn refused(text: &str) -> String {
        Rig::from_text(Path::new("rig.toml"), text)
            .expect_err(text)
            .to_string()
    }

    fn loads(text: &str) -> Rig {
        Rig::from_text(Path::new("rig.toml"), text).unwrap()
    }

    /// `[bus] master_id = 1` used to pass: the clash check ran before `[bus]` was read.
    #[test]
    fn the_three_node_ids_are_distinct_whichever_table_comes_last() {
        assert_eq!(
            refused("[bus]\nmaster_id = 1\n"),
            "rig.toml:2: `[bus] master_id` = 1 is also the drive's node id (`[drive] node_id` = 1 (the default)): the master, the drive and the encoder need three distinct node ids"
        );
        assert_eq!(
            refused("[bus]\nmaster_id = 9\n[encoder]\nnode_id = 9\n"),
            "rig.toml:2: `[bus] master_id` = 9 is also the encoder's node id (`[encoder] node_id` = 9): the master, the drive and the encoder need three distinct node ids"
        );
        assert_eq!(
            refused("[drive]\nnode_id = 4\n[encoder]\nnode_id = 4\n"),
            "rig.toml:4: the drive and the encoder both have node id 4 (`[drive] node_id` = 4, `[encoder] node_id` = 4): the master, the drive and the encoder need three distinct node ids"
        );
        let rig = loads("[bus]\nmaster_id = 3\n[drive]\nnode_id = 2\n[encoder]\nnode_id = 1\n");
        assert_eq!((rig.master_id, rig.drive_id, rig.encoder_id), (3, 2, 1));
    }

    /// SYNC against the nodes' COB-IDs as the file sets them, the master's heartbeat
    /// included (its id comes from `[bus]` too).
    #[test]
    fn sync_is_on_no_cob_id_of_the_nodes_as_the_file_sets_them() {
        assert_eq!(
            refused("[bus]\nmaster_id = 0x10\nsync_cob_id = 0x710\n"),
            "rig.toml:3: `[bus] sync_cob_id` = 0x710 is the COB-ID of the master's heartbeat: choose one no node uses (default 0x080)"
        );
        assert!(
            refused("[bus]\nsync_cob_id = 0x205\n[drive]\nnode_id = 5\n").starts_with(
                "rig.toml:2: `[bus] sync_cob_id` = 0x205 is the COB-ID of the drive's RPDO1"
            )
        );
        assert!(refused("[bus]\nsync_cob_id = 0x000\n").contains("1..=0x7FF"));
        assert_eq!(loads("[bus]\nsync_cob_id = 0x710\n").sync_cob_id, 0x710);
    }

    /// 125 kbit/s at 1 kHz is 380 % of the bus; 1 Mbit/s carries 1 kHz at 47.5 % and
    /// 1473 Hz at the 70 % bound.
    #[test]
    fn the_cyclic_frames_fit_in_the_stated_share_of_the_bus() {
        assert_eq!(
            refused("[bus]\nbitrate = 125000\n"),
            "rig.toml:2: `[bus] bitrate` = 125000 bit/s carries the loop's 5 frames per cycle (SYNC, drive TPDO1 and TPDO2, encoder TPDO1, drive RPDO1: 475 bits at most) at 1000 Hz only at 380.0 % bus load, more than 70 % (the rest is headroom for SDO, EMCY, heartbeats and retransmissions): raise `bitrate` to 800000, or lower `rate_hz` to at most 184 Hz"
        );
        let e = refused("rate_hz = 2000.0\n");
        assert!(
            e.starts_with("rig.toml:1: `[bus] bitrate` = 1000000 bit/s (the default) carries")
                && e.contains("at 2000 Hz only at 95.0 % bus load")
                && e.ends_with(": lower `rate_hz` to at most 1473 Hz"),
            "{e}"
        );
        assert_eq!(loads("rate_hz = 1473.0\n").rate_hz, 1473.0);
        assert_eq!(
            loads("rate_hz = 100.0\n[bus]\nbitrate = 125000\nmissing_tpdo_ms = 10\n").bitrate,
            125_000
        );
    }

    /// `rpdo_timeout_ms = 1` at 100 Hz: a deadline shorter than the period.
    #[test]
    fn the_rpdo_deadline_is_two_periods_to_a_second() {
        let at_100 = "rate_hz = 100.0\n[bus]\nmissing_tpdo_ms = 10\n[drive]\n";
        assert_eq!(
            refused(&format!("{at_100}rpdo_timeout_ms = 1\n")),
            "rig.toml:5: `[drive] rpdo_timeout_ms` = 1 ms is shorter than 2 control periods (20 ms at `rate_hz` = 100 Hz): the loop sends once a period, so the deadline would trip at the least jitter; give at least 20 ms"
        );
        assert!(
            refused(&format!("{at_100}rpdo_timeout_ms = 1001\n"))
                .starts_with("rig.toml:5: `[drive] rpdo_timeout_ms` = 1001 ms is beyond 1000 ms")
        );
        assert_eq!(
            loads(&format!("{at_100}rpdo_timeout_ms = 20\n")).drive_rpdo_timeout_ms,
            20
        );
        // The default 20 ms at 10 Hz: the line of `rate_hz`, the default named.
        assert!(
            refused("rate_hz = 10.0\n[bus]\nmissing_tpdo_ms = 100\n").starts_with(
                "rig.toml:1: `[drive] rpdo_timeout_ms` = 20 ms (the default) is shorter than 2 control periods (200 ms"
            )
        );
    }

    #[test]
    fn the_missing_tpdo_patience_is_one_period_to_a_second() {
        assert_eq!(
            refused("[bus]\nmissing_tpdo_ms = 100000\n"),
            "rig.toml:2: `[bus] missing_tpdo_ms` = 100000 ms is beyond 1000 ms: an input missing that long is no longer a control loop (a host that stalls for tens of ms needs 100-200 ms)"
        );
        assert_eq!(
            refused("rate_hz = 100.0\n[bus]\nmissing_tpdo_ms = 3\n"),
            "rig.toml:3: `[bus] missing_tpdo_ms` = 3 ms is shorter than one control period (10 ms at `rate_hz` = 100 Hz): a TPDO answers one SYNC a period; give at least 10 ms"
        );
        assert_eq!(
            loads("[bus]\nmissing_tpdo_ms = 1000\n").missing_tpdo_ms,
            1000
        );
    }

    #[test]
    fn the_consumer_heartbeat_outlasts_the_master_s_by_a_period() {
        assert_eq!(
            refused("[drive]\nheartbeat_consumer_ms = 51\n"),
            "rig.toml:2: `[drive] heartbeat_consumer_ms` = 51 ms must exceed the master's heartbeat period plus one control period (`[bus] master_heartbeat_ms` = 50 ms (the default) + 1 ms at 1000 Hz: the loop sends the heartbeat between cycles), else the drive stops on a heartbeat that is on time"
        );
        assert!(
            refused("[drive]\nheartbeat_consumer_ms = 2000\n").starts_with(
                "rig.toml:2: `[drive] heartbeat_consumer_ms` = 2000 ms is beyond 1000 ms"
            )
        );
        assert!(
            refused("[drive]\nheartbeat_consumer_ms = 0\n[bus]\nmaster_heartbeat_ms = 5000\n")
                .starts_with("rig.toml:4: `[bus] master_heartbeat_ms` = 5000 ms is beyond 1000 ms")
        );
        assert_eq!(
            loads("[drive]\nheartbeat_consumer_ms = 52\n").drive_heartbeat_consumer_ms,
            52
        );
    }

    /// 100 periods of 100 ms (the benchmark's slow guest) is the bound; 1000 is refused
    /// for both slaves, each naming its heartbeat.
    #[test]
    fn a_lost_node_is_noticed_within_ten_seconds() {
        assert_eq!(
            loads("[bus]\nheartbeat_timeout_periods = 100\n").heartbeat_timeout_periods,
            100
        );
        let e = Rig::from_text(
            Path::new("rig.toml"),
            "[bus]\nheartbeat_timeout_periods = 1000\n[encoder]\nheartbeat_ms = 10\n",
        )
        .unwrap_err();
        let all: Vec<String> = e.problems().map(|p| p.message.clone()).collect();
        assert_eq!(
            all,
            [
                "the drive's heartbeat would be missed for 100000 ms before it is lost (`[bus] heartbeat_timeout_periods` = 1000 x `[drive] heartbeat_ms` = 100 ms (the default)), beyond 10000 ms: that is no longer supervision; lower one of them",
            ]
        );
    }

    #[test]
    fn a_required_object_is_one_the_rig_writes() {
        assert_eq!(
            refused("[drive]\nrequired = [\"rpdo_event_timer\"]\nrpdo_timeout_ms = 0\n"),
            "rig.toml:2: `[drive] required` lists `rpdo_event_timer`, but `[drive] rpdo_timeout_ms` = 0 switches it off (the object is then not written): set a deadline or drop it from `required`"
        );
        assert!(
            refused("[drive]\nheartbeat_consumer_ms = 0\nrequired = [\"consumer_heartbeat\"]\n")
                .contains(
                    "`consumer_heartbeat`, but `[drive] heartbeat_consumer_ms` = 0 switches it off"
                )
        );
    }

    /// `standstill_rpm = 100000` made any speed a standstill; the bound is 5 % of the
    /// motor's top speed, 44 rad/s x 14 = 5882 rpm for the paper's plant.
    #[test]
    fn the_quick_stop_is_held_to_the_motor_s_top_speed() {
        assert_eq!(
            refused("[quick_stop]\nstandstill_rpm = 100000\n"),
            "rig.toml:2: `[quick_stop] standstill_rpm` = 100000 rpm is not standstill: at most 5 % of the motor's top speed (5882 rpm: the plant's omega_max_rad_s = 44 rad/s times the gear ratio 14), 294 rpm, or a turning motor counts as at rest"
        );
        assert_eq!(
            loads("[quick_stop]\nstandstill_rpm = 294\n")
                .quick_stop
                .standstill_rpm,
            294
        );
        assert!(
            refused("[quick_stop]\nstandstill_rpm = 295\n").contains("295 rpm is not standstill")
        );
        assert_eq!(
            refused("[quick_stop]\ndeceleration_rpm_s = 1\n"),
            "rig.toml:2: `[quick_stop] deceleration_rpm_s` = 1 rpm/s takes 5882367 ms to stop the motor from its top speed (5882 rpm), more than 1000 ms: give at least 5883 rpm/s"
        );
        assert_eq!(
            loads("[quick_stop]\ndeceleration_rpm_s = 5883\n")
                .quick_stop
                .deceleration_rpm_s,
            5883
        );
    }

    /// The bound follows the plant: a plant with a faster motor allows a larger
    /// threshold, and a wider winch a larger torque.
    #[test]
    fn the_plant_s_bounds_come_from_the_plant_file() {
        let dir = std::env::temp_dir().join(format!("sea-rig-cross-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("plant.toml"),
            "omega_max_rad_s = 88.0\nwinch_radius_m = 0.02\n",
        )
        .unwrap();
        let rig_path = dir.join("rig.toml");
        let text = "plant = \"plant.toml\"\n[quick_stop]\nstandstill_rpm = 500\n[limits]\nmax_abs_tau_h_nm = 2.0\n";
        let rig = Rig::from_text(&rig_path, text).unwrap();
        assert!((rig.max_motor_rpm() - 11_764.7).abs() < 0.1);
        let e = Rig::from_text(&rig_path, &text.replace("2.0", "3.0"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(
                "`[limits] max_abs_tau_h_nm` = 3 Nm is 150 N at the handle (winch radius 0.02 m)"
            ),
            "{e}"
        );
        // A plant file that fails is reported, and the rules that need it are skipped.
        std::fs::write(dir.join("plant.toml"), "gear_ratio = -1.0\n").unwrap();
        let e = Rig::from_text(
            &rig_path,
            "plant = \"plant.toml\"\n[quick_stop]\nstandstill_rpm = 100000\n",
        )
        .unwrap_err();
        assert_eq!(e.problems().count(), 1, "{e}");
        assert!(
            e.path.ends_with("plant.toml") && e.message.contains("gear_ratio"),
            "{e}"
        );
    }

    #[test]
    fn the_torque_limit_is_a_force_a_hand_may_take() {
        assert_eq!(
            refused("[limits]\nmax_abs_tau_h_nm = 2.0\n"),
            "rig.toml:2: `[limits] max_abs_tau_h_nm` = 2 Nm is 276 N at the handle (winch radius 0.00725 m), more than a hand may be pressed with (140 N, ISO/TS 15066 for the hand): at most 1.0150 Nm"
        );
        assert_eq!(
            loads("[limits]\nmax_abs_tau_h_nm = 1.0\n")
                .limits
                .max_abs_tau_h_nm,
            1.0
        );
    }

    #[test]
    fn the_handle_encoder_resolves_the_travel() {
        let e = Rig::from_text(
            Path::new("rig.toml"),
            "[encoder]\nresolution_um = 300.0\nnoise_um = 300\n",
        )
        .unwrap_err();
        let lines: Vec<_> = e.problems().map(|p| (p.line, p.message.clone())).collect();
        assert_eq!(
            lines,
            [
                (Some(2), "`[encoder] resolution_um` = 300 um is more than 1 % of `[limits] handle_travel_m` = 0.025 m (the default) (250 um): the encoder would not measure the hand's motion".to_string()),
                (Some(3), "`[encoder] noise_um` = 300 um is more than 1 % of `[limits] handle_travel_m` = 0.025 m (the default) (250 um): the encoder would not measure the hand's motion".to_string()),
            ]
        );
        // A longer travel allows a coarser encoder.
        assert_eq!(
            loads("[encoder]\nresolution_um = 300.0\n[limits]\nhandle_travel_m = 0.05\n")
                .sensors
                .encoder_resolution_um,
            300.0
        );
    }

    /// A value refused on its own is not reported again by a rule between values: the
    /// rig keeps the default there, and a clash with the default would mislead.
    #[test]
    fn a_refused_value_is_reported_once() {
        let e = Rig::from_text(
            Path::new("rig.toml"),
            "[drive]\nnode_id = 0\n[encoder]\nnode_id = 1\n",
        )
        .unwrap_err();
        assert_eq!(e.problems().count(), 1, "{e}");
        assert!(
            e.message
                .contains("`[drive] node_id` must be a CANopen node id 1..=127, got 0"),
            "{e}"
        );
    }
}
