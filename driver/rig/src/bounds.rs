//! The bounds a rig file's values are held to at load ([`crate::Rig::from_text`]), each
//! with why. A value beyond one is refused naming its key, its value and the bound; every
//! problem of a file is reported at once.
//!
//! Besides these, the rules that relate values to each other: the three node ids
//! (`[drive] node_id`, `[encoder] node_id`, `[bus] master_id`) are distinct, and
//! `[bus] sync_cob_id` is none of the COB-IDs the nodes use (CiA 301's predefined
//! connection set: EMCY, TPDO1/2, RPDO1, SDO, heartbeat; NMT 0x000).

/// Largest share of `[bus] bitrate` the loop's cyclic frames may take at `rate_hz`,
/// percent: 70. Per cycle the bus carries SYNC, the drive's TPDO1 and TPDO2, the
/// encoder's TPDO1 and the drive's RPDO1 (475 bits at most with bit stuffing: 47.5 % of
/// 1 Mbit/s at 1 kHz). The other 30 % is headroom for the traffic that is not cyclic but
/// must get through: SDO transfers, EMCY frames, the nodes' and the master's heartbeats
/// (a few frames per 100 ms) and the retransmission of a frame hit by an error; and a
/// frame that waits for arbitration on a nearly full bus arrives late in the period. The
/// usual guideline for CANopen is to stay well below full load, 70 % at most.
pub const MAX_BUS_LOAD_PERCENT: f64 = 70.0;

/// The longest deadline after which a missing input or command stops the actuator, ms:
/// 1000. It bounds `[bus] missing_tpdo_ms`, `[drive] rpdo_timeout_ms`,
/// `[drive] heartbeat_consumer_ms`, `[bus] master_heartbeat_ms` (which the consumer
/// watches) and a `[[drive.sdo]]` entry with `deadline_ms = true`. An input missing for
/// longer than a second is no longer a control loop but an outage, and the drive runs on
/// its last command meanwhile: at the plant's velocity limit (44 rad/s at the winch) a
/// second is 7 turns of the winch. The slow test guest uses 200-1000 ms.
pub const MAX_DEADLINE_MS: u32 = 1000;

/// The shortest deadline on the loop's own traffic that a node enforces
/// (`[drive] rpdo_timeout_ms`, a `[[drive.sdo]]` entry with `deadline_ms = true`), in
/// control periods: 2. RPDO1 comes once a period, so a deadline of one period trips at
/// the least jitter of the loop or the bus. (`[bus] missing_tpdo_ms` may be as short as
/// one period: the driver counts it from the SYNC a TPDO did not answer.)
pub const MIN_NODE_DEADLINE_PERIODS: f64 = 2.0;

/// The longest time a slave's heartbeat may be missing before the driver reports it
/// lost, `heartbeat_ms * [bus] heartbeat_timeout_periods`, ms: 10,000. The heartbeat
/// catches a node that is gone while the loop is not cycling; noticed more than 10 s
/// late it is no longer supervision (the slowest host the project runs on, the emulated
/// test guest, uses 100 periods of 100 ms). It also keeps the product, which the loop
/// forms in nanoseconds, far inside `u64`.
pub const MAX_HEARTBEAT_LOSS_MS: u64 = 10_000;

/// Largest `[quick_stop] standstill_rpm` as a share of the motor's top speed (the plant's
/// `omega_max_rad_s` times the gear ratio, in motor rpm, the unit of 0x606C): 5 %
/// (294 rpm for the paper's plant, whose default is 20 rpm). A drive still turning at a
/// twentieth of its top speed is not at rest; a larger threshold counts any speed as
/// standstill and disables the power stage while the motor turns.
pub const MAX_STANDSTILL_SHARE: f64 = 0.05;

/// The longest a quick stop's ramp may take from the motor's top speed to rest, ms: 1000.
/// It bounds `[quick_stop] deceleration_rpm_s` from below (5,882 rpm/s for the paper's
/// plant, whose default of 500,000 rpm/s takes 11.8 ms): a quick stop that takes longer
/// than a second is not quick, and the winch turns on meanwhile.
pub const MAX_QUICK_STOP_RAMP_MS: f64 = 1000.0;

/// Longest `[quick_stop] standstill_ms` and `timeout_margin_ms`, ms: 1000 each. The drive's
/// velocity loop settles within about 0.1 s (the paper's `V(s)`); a motor within the
/// standstill threshold for a second is at rest, and a drive that has not stopped a
/// second after its ramp will not: the master then disables the power stage.
pub const MAX_QUICK_STOP_HOLD_MS: u32 = 1000;

/// Largest `[drive] increments_per_rev`, a whole number: 2^24 = 16,777,216, a 24-bit
/// single-turn encoder, the finest in common use on servo motors. The position actual
/// value 0x6064 is an `i32` in these increments: at 2^24 it spans +-128 motor turns
/// (+-9 winch turns at 14:1), more than the cable's travel; at 2^31 it would wrap within
/// one motor turn.
pub const MAX_INCREMENTS_PER_REV: f64 = 16_777_216.0;

/// Largest handle force the spring torque limit may allow, N:
/// `[limits] max_abs_tau_h_nm / winch_radius_m <= 140`. ISO/TS 15066 (collaborative
/// robots) allows 140 N of quasi-static contact force on the hand and fingers; a limit
/// beyond what a hand may be pressed with is no limit for a hand-held handle. (The
/// default 0.15 Nm is 21 N at the paper's 7.25 mm winch.)
pub const MAX_HANDLE_FORCE_N: f64 = 140.0;

/// Largest `[limits] handle_travel_m`, either side of zero, m: 0.5. A span of 1 m is more
/// than an adult's arm can follow holding a handle (the arm's reach is about 0.7 m); the
/// paper's handle moves +-25 mm.
pub const MAX_HANDLE_TRAVEL_M: f64 = 0.5;

/// Largest `[limits] max_handle_speed_m_s`, m/s: 5. Fast human reaching peaks at 1-2 m/s
/// at the hand (the default is 1 m/s, and the paper's 6 Hz chirp of 1 rad peaks at
/// 0.27 m/s); the limit is the glitch detector's (a larger encoder step between two
/// cycles is a glitch), and beyond 5 m/s it would pass steps of 5 mm per cycle at 1 kHz.
pub const MAX_HANDLE_SPEED_M_S: f64 = 5.0;

/// Largest `min_env_damping`, N s/m at the handle: 20. It is the damping the hand may be
/// relied on to add, so it must be below what any hand holding the handle has. Human
/// arm damping identified at the hand spans about 2-20 N s/m, relaxed to co-contracted
/// (Dolan, Friedman & Nagurka, "Dynamic and loaded impedance components in the
/// maintenance of human arm posture", IEEE Trans. SMC 23(3):698-709, 1993; Tsuji et al.,
/// "Human hand impedance characteristics during maintained posture", Biol. Cybern.
/// 72:475-485, 1995; van Beek et al., Sci. Rep. 5:18004, 2015, fit B = 6.45 N s/m for a
/// postural grasp). 20 N s/m is the top of that range: more is damping no hand adds, and
/// would let in a controller that feeds energy to a relaxed hand. The default, 1 N s/m,
/// is below every measurement.
pub const MAX_ENV_DAMPING_N_S_PER_M: f64 = 20.0;

/// Largest handle encoder resolution and noise (`[encoder] resolution_um`, `noise_um`)
/// as a share of `[limits] handle_travel_m`: 1 % (250 um for the default 25 mm). With
/// fewer than 100 counts across half the travel, or noise of that size, the encoder no
/// longer measures the hand's motion (the default is 1 um, 0.5 um RMS).
pub const MAX_ENCODER_SHARE_OF_TRAVEL: f64 = 0.01;

/// Largest `[sim] backlash_rad`, rad of winch angle: 0.1 (5.7 degrees). A servo gear
/// head's backlash is arcminutes (the default 1 mrad is 3.4'); 0.1 rad is already a worn
/// gear, and more is no gear head the simulator should model.
pub const MAX_BACKLASH_RAD: f64 = 0.1;
