//! The drive's application (CiA 402, mode 9 cyclic synchronous velocity): the device
//! control state machine, the synchronous RPDO latch and the velocity command it
//! hands to the mechanics.
//!
//! Timing (the one-sample delay of `sea_synth::sampled`): RPDO1 (controlword 0x6040 +
//! target velocity 0x60FF) is latched at the next SYNC; the command it sets is held from
//! that SYNC to the following one, so the samples sent at SYNC k+2 are the first to
//! show a target sent after the samples of SYNC k.

use sea_canopen::cia402::{self, STATUSWORD_REMOTE, State};
use sea_canopen::emcy::Emcy;
use sea_canopen::od::{self, Address};
use sea_canopen::pdo::DriveRpdo1;
use sea_canopen::sdo::AbortCode;
use sea_rig::Rig;

use crate::dictionary::Dictionary;

/// A quick stop brings the command from full speed (`omega_max`) to zero within this
/// time, s (a linear ramp, then held at zero until disable voltage).
pub const QUICK_STOP_S: f64 = 0.010;

/// Error register 0x1001 bits (CiA 301): generic error, and the class of the code.
pub fn error_register_bits(code: u16) -> u8 {
    let class = match code >> 12 {
        0x2 => 0x02,       // current
        0x3 => 0x04,       // voltage
        0x4 => 0x08,       // temperature
        0x8 => 0x10,       // communication
        0x6 | 0x5 => 0x80, // device / manufacturer specific
        _ => 0x00,
    };
    0x01 | class
}

/// The drive's state beyond its dictionary.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveApp {
    /// CiA 402 state.
    pub state: State,
    /// The last controlword applied (for the fault reset edge).
    controlword: u16,
    /// The last RPDO1 received since the previous SYNC.
    pending: Option<DriveRpdo1>,
    /// The command held over the current period, rad/s (`omega_d + d`).
    command: f64,
    /// Largest decrease of the command per period in quick stop, rad/s.
    quick_stop_step: f64,
}

impl DriveApp {
    /// A drive that has just booted: Not ready to switch on, which it leaves by itself
    /// for Switch on disabled once its boot-up is sent (see [`DriveApp::booted`]).
    pub fn new(rig: &Rig) -> Self {
        Self {
            state: State::NotReadyToSwitchOn,
            controlword: 0,
            pending: None,
            command: 0.0,
            quick_stop_step: rig.plant.omega_max_rad_s * rig.dt_s() / QUICK_STOP_S,
        }
    }

    /// Initialisation done: Not ready to switch on -> Switch on disabled.
    pub fn booted(&mut self, od: &mut Dictionary) {
        if self.state == State::NotReadyToSwitchOn {
            self.state = State::SwitchOnDisabled;
        }
        self.publish(od);
    }

    /// The statusword 0x6041.
    pub fn statusword(&self) -> u16 {
        self.state.statusword_bits() | STATUSWORD_REMOTE
    }

    /// The command held over the current period, rad/s.
    pub fn command(&self) -> f64 {
        self.command
    }

    fn publish(&self, od: &mut Dictionary) {
        od.set(od::STATUSWORD, self.statusword().into());
    }

    /// Applies a controlword now; returns the EMCY to send (error reset, after a
    /// fault reset).
    pub fn apply_controlword(&mut self, od: &mut Dictionary, cw: u16) -> Option<Emcy> {
        let before = self.state;
        self.state = cia402::transition(self.state, cw, self.controlword);
        self.controlword = cw;
        od.set(od::CONTROLWORD, cw.into());
        self.publish(od);
        (before == State::Fault && self.state != State::Fault).then(|| {
            od.set(od::ERROR_REGISTER, 0);
            Emcy {
                code: 0x0000,
                register: 0,
                vendor: [0; 5],
            }
        })
    }

    /// The device's checks and effects of an SDO write that passed the dictionary's:
    /// only mode 9 is accepted for 0x6060 (0x6061 then mirrors it); a controlword acts
    /// at once. An EMCY to send goes to `emcy`.
    pub fn on_write(
        &mut self,
        od: &mut Dictionary,
        a: Address,
        v: i64,
        emcy: &mut Option<Emcy>,
    ) -> Result<(), AbortCode> {
        if a == od::MODES_OF_OPERATION {
            if v != i64::from(od::MODE_CSV) {
                return Err(AbortCode::INVALID_VALUE);
            }
            od.set(od::MODES_OF_OPERATION_DISPLAY, v);
        } else if a == od::CONTROLWORD {
            *emcy = self.apply_controlword(od, v as u16);
        }
        Ok(())
    }

    /// Keeps an RPDO1 for the next SYNC (the last one received wins).
    pub fn receive_rpdo(&mut self, r: DriveRpdo1) {
        self.pending = Some(r);
    }

    /// At a SYNC: applies the RPDO1 received since the previous one (controlword now,
    /// target velocity into 0x60FF). Returns an EMCY to send.
    pub fn latch(&mut self, od: &mut Dictionary) -> Option<Emcy> {
        let r = self.pending.take()?;
        od.set(od::TARGET_VELOCITY, r.target_rpm.into());
        self.apply_controlword(od, r.controlword)
    }

    /// Sets the command for the period starting now: in Operation enabled with mode 9,
    /// the target 0x60FF as `omega_d` saturated at `omega_max`, plus the disturbance
    /// `d`; in Quick stop active and Fault reaction active, a ramp to zero (the fault
    /// reaction ends in Fault once the command is zero); otherwise zero.
    pub fn next_command(&mut self, od: &Dictionary, rig: &Rig, d: f64) -> f64 {
        let was_at_rest = self.command == 0.0;
        let csv = od.get(od::MODES_OF_OPERATION_DISPLAY) == Some(od::MODE_CSV.into());
        self.command = match self.state {
            State::OperationEnabled if csv => {
                let target = od.get(od::TARGET_VELOCITY).unwrap_or(0) as f64;
                let w = rig.plant.omega_max_rad_s;
                rig.omega_d_rad_s(target).clamp(-w, w) + d
            }
            State::QuickStopActive | State::FaultReactionActive => {
                let step = self.quick_stop_step;
                self.command - self.command.clamp(-step, step)
            }
            _ => 0.0,
        };
        if self.state == State::FaultReactionActive && self.command == 0.0 {
            self.state = State::Fault;
        }
        self.end_quick_stop(od, was_at_rest);
        self.command
    }

    /// How a quick stop ends, by the quick stop option code 0x605A (CiA 402): 0 disable
    /// drive function (Switch on disabled at once, the power stage off); 1..=4 slow down,
    /// then Switch on disabled once at rest (this device ramps at its quick-stop ramp
    /// for all four, and reports Quick stop active for the period it comes to rest);
    /// 5..=8 slow down and stay in Quick stop active until the master disables the
    /// voltage (the default, 6).
    fn end_quick_stop(&mut self, od: &Dictionary, was_at_rest: bool) {
        if self.state != State::QuickStopActive {
            return;
        }
        let option = od.get(od::QUICK_STOP_OPTION).unwrap_or(6);
        if option == 0 || ((1..=4).contains(&option) && was_at_rest && self.command == 0.0) {
            self.state = State::SwitchOnDisabled;
            self.command = 0.0;
        }
    }

    /// A lost connection (a watchdog of [`crate::watchdog`] tripped) with EMCY code
    /// `code`, handled by the abort connection option code 0x6007 (CiA 402): 1 (the
    /// default) fault signal, [`DriveApp::fault_reaction`]; 2 disable voltage (Switch on
    /// disabled from any powered state); 3 quick stop (from Operation enabled, then as
    /// 0x605A says); 0 no action. Returns the EMCY, which is due in every case.
    pub fn connection_abort(&mut self, od: &mut Dictionary, code: u16) -> Emcy {
        match od.get(od::ABORT_CONNECTION_OPTION).unwrap_or(1) {
            1 => return self.fault_reaction(od, code),
            2 if matches!(
                self.state,
                State::OperationEnabled
                    | State::QuickStopActive
                    | State::SwitchedOn
                    | State::ReadyToSwitchOn
            ) =>
            {
                self.state = State::SwitchOnDisabled;
                self.command = 0.0;
                self.pending = None;
            }
            3 if self.state == State::OperationEnabled => {
                self.state = State::QuickStopActive;
                self.pending = None;
            }
            _ => {}
        }
        self.publish(od);
        Emcy {
            code,
            register: error_register_bits(code),
            vendor: [0; 5],
        }
    }

    /// A communication fault (a watchdog of [`crate::watchdog`]) with EMCY code `code`:
    /// in Operation enabled or Quick stop active the fault reaction starts (the quick
    /// stop ramp of [`QUICK_STOP_S`], then Fault), in Switched on the drive enters Fault
    /// at once; either way the error register 0x1001 is set. With the power stage off
    /// (Switch on disabled, Ready to switch on) or already in Fault only the EMCY is
    /// due. Returns the EMCY.
    pub fn fault_reaction(&mut self, od: &mut Dictionary, code: u16) -> Emcy {
        let bits = error_register_bits(code);
        match self.state {
            State::OperationEnabled | State::QuickStopActive => {
                self.state = State::FaultReactionActive;
                self.pending = None;
            }
            State::SwitchedOn => {
                self.state = State::Fault;
                self.command = 0.0;
                self.pending = None;
            }
            _ => {}
        }
        let register = if matches!(self.state, State::Fault | State::FaultReactionActive) {
            let r = od.get(od::ERROR_REGISTER).unwrap_or(0) as u8 | bits;
            od.set(od::ERROR_REGISTER, r.into());
            r
        } else {
            bits
        };
        self.publish(od);
        Emcy {
            code,
            register,
            vendor: [0; 5],
        }
    }

    /// Ends a fault reaction at once (command zero, Fault), and a quick stop whose
    /// option code 0x605A ends in Switch on disabled (0..=4): when no period is stepped
    /// to ramp it down (SYNC-locked without SYNCs), after [`QUICK_STOP_S`] of wall clock.
    pub fn end_fault_reaction(&mut self, od: &mut Dictionary) {
        if self.state == State::FaultReactionActive {
            self.state = State::Fault;
            self.command = 0.0;
            self.publish(od);
        } else if self.state == State::QuickStopActive
            && (0..=4).contains(&od.get(od::QUICK_STOP_OPTION).unwrap_or(6))
        {
            self.state = State::SwitchOnDisabled;
            self.command = 0.0;
            self.publish(od);
        }
    }

    /// An injected fall out of Operation enabled without a command: to Switch on
    /// disabled (power stage off: the command is zero at once) or to Quick stop active
    /// (the ramp). `false`, and nothing changes, when the drive is not in Operation
    /// enabled.
    pub fn leave_operation(&mut self, od: &mut Dictionary, to: State) -> bool {
        if self.state != State::OperationEnabled {
            return false;
        }
        self.state = to;
        if to != State::QuickStopActive {
            self.command = 0.0;
        }
        self.pending = None;
        self.publish(od);
        true
    }

    /// A fault: the drive stops at once (fault reaction) and enters Fault; returns the
    /// EMCY announcing it.
    pub fn fault(&mut self, od: &mut Dictionary, code: u16) -> Emcy {
        self.state = State::Fault;
        self.command = 0.0;
        self.pending = None;
        let register = error_register_bits(code);
        od.set(od::ERROR_REGISTER, register.into());
        self.publish(od);
        Emcy {
            code,
            register,
            vendor: [0; 5],
        }
    }

    /// The node stopped exchanging PDOs (left NMT operational): a drive in Operation
    /// enabled can no longer be commanded, so it quick-stops (the reaction of CiA 402
    /// abort connection option code 3).
    pub fn connection_lost(&mut self, od: &mut Dictionary) {
        if self.state == State::OperationEnabled {
            self.state = State::QuickStopActive;
            self.publish(od);
        }
        self.pending = None;
    }

    /// A node reset restarts the application (the mechanics keep their position).
    pub fn reset(&mut self, rig: &Rig, od: &mut Dictionary) {
        *self = Self::new(rig);
        self.booted(od);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sea_canopen::cia402::Controlword;

    fn enabled(rig: &Rig) -> (DriveApp, Dictionary) {
        let mut od = Dictionary::drive(rig);
        let mut app = DriveApp::new(rig);
        app.booted(&mut od);
        od.set(od::MODES_OF_OPERATION_DISPLAY, 9);
        for cw in [
            Controlword::SHUTDOWN,
            Controlword::SWITCH_ON,
            Controlword::ENABLE_OPERATION,
        ] {
            app.apply_controlword(&mut od, cw);
        }
        assert_eq!(app.state, State::OperationEnabled);
        (app, od)
    }

    #[test]
    fn the_command_follows_the_target_saturated() {
        let rig = Rig::default();
        let (mut app, mut od) = enabled(&rig);
        od.set(od::TARGET_VELOCITY, rig.target_rpm(2.0).into());
        let u = app.next_command(&od, &rig, 0.25);
        assert!((u - (rig.omega_d_rad_s(rig.target_rpm(2.0).into()) + 0.25)).abs() < 1e-12);
        od.set(od::TARGET_VELOCITY, rig.target_rpm(-100.0).into());
        assert_eq!(app.next_command(&od, &rig, 0.0), -rig.plant.omega_max_rad_s);
        // Without mode 9 the drive does not track.
        od.set(od::MODES_OF_OPERATION_DISPLAY, 0);
        assert_eq!(app.next_command(&od, &rig, 0.0), 0.0);
    }

    #[test]
    fn quick_stop_ramps_to_zero_within_10_ms_and_holds() {
        let rig = Rig::default();
        let (mut app, mut od) = enabled(&rig);
        od.set(od::TARGET_VELOCITY, rig.target_rpm(44.0).into());
        app.next_command(&od, &rig, 0.0);
        app.apply_controlword(&mut od, Controlword::QUICK_STOP);
        assert_eq!(app.state, State::QuickStopActive);
        let periods = (QUICK_STOP_S * rig.rate_hz).round() as usize;
        let mut u = f64::NAN;
        for _ in 0..periods {
            u = app.next_command(&od, &rig, 0.0);
        }
        assert!(u.abs() < 1e-9, "{u} after {periods} periods");
        app.apply_controlword(&mut od, Controlword::ENABLE_OPERATION);
        assert_eq!(app.state, State::QuickStopActive, "until disable voltage");
        app.apply_controlword(&mut od, Controlword::DISABLE_VOLTAGE);
        assert_eq!(app.state, State::SwitchOnDisabled);
    }

    #[test]
    fn a_fault_announces_itself_and_a_reset_clears_it() {
        let rig = Rig::default();
        let (mut app, mut od) = enabled(&rig);
        let e = app.fault(&mut od, Emcy::OVERCURRENT);
        assert_eq!((e.code, e.register), (0x2310, 0x03));
        assert_eq!(od.get(od::ERROR_REGISTER), Some(0x03));
        assert_eq!(State::from_statusword(app.statusword()), Some(State::Fault));
        let reset = app
            .apply_controlword(&mut od, Controlword::FAULT_RESET)
            .unwrap();
        assert_eq!((reset.code, app.state), (0, State::SwitchOnDisabled));
        assert_eq!(od.get(od::ERROR_REGISTER), Some(0));
    }

    #[test]
    fn a_communication_fault_ramps_down_then_faults() {
        let rig = Rig::default();
        let (mut app, mut od) = enabled(&rig);
        od.set(od::TARGET_VELOCITY, rig.target_rpm(44.0).into());
        app.next_command(&od, &rig, 0.0);
        let e = app.fault_reaction(&mut od, Emcy::RPDO_TIMEOUT);
        assert_eq!((e.code, e.register), (0x8250, 0x11));
        assert_eq!(app.state, State::FaultReactionActive);
        assert_eq!(
            app.apply_controlword(&mut od, Controlword::ENABLE_OPERATION),
            None
        );
        assert_eq!(app.state, State::FaultReactionActive, "ignores commands");
        // The ramp takes 10 periods from full speed (11 with rounding).
        let periods = (QUICK_STOP_S * rig.rate_hz).round() as usize;
        let mut n = 0;
        while app.state == State::FaultReactionActive {
            let u = app.next_command(&od, &rig, 0.0);
            n += 1;
            assert_eq!(u == 0.0, app.state == State::Fault);
            assert!(n <= periods + 1, "still ramping: {u}");
        }
        assert!(n >= periods, "{n} periods");
        assert_eq!(od.get(od::ERROR_REGISTER), Some(0x11));
        // With the power stage off, only the EMCY.
        let mut off = DriveApp::new(&rig);
        let mut od2 = Dictionary::drive(&rig);
        off.booted(&mut od2);
        let e = off.fault_reaction(&mut od2, Emcy::HEARTBEAT);
        assert_eq!((e.code, off.state), (0x8130, State::SwitchOnDisabled));
        assert_eq!(od2.get(od::ERROR_REGISTER), Some(0));
        // Without steps, the reaction is ended on the wall clock.
        let (mut app, mut od) = enabled(&rig);
        app.fault_reaction(&mut od, Emcy::HEARTBEAT);
        app.end_fault_reaction(&mut od);
        assert_eq!((app.state, app.command()), (State::Fault, 0.0));
    }

    #[test]
    fn leaving_operation_without_a_command() {
        let rig = Rig::default();
        let (mut app, mut od) = enabled(&rig);
        od.set(od::TARGET_VELOCITY, rig.target_rpm(10.0).into());
        app.next_command(&od, &rig, 0.0);
        assert!(app.leave_operation(&mut od, State::SwitchOnDisabled));
        assert_eq!(app.command(), 0.0);
        assert_eq!(
            State::from_statusword(app.statusword()),
            Some(State::SwitchOnDisabled)
        );
        assert!(!app.leave_operation(&mut od, State::QuickStopActive));
        let (mut app, mut od) = enabled(&rig);
        od.set(od::TARGET_VELOCITY, rig.target_rpm(10.0).into());
        let u = app.next_command(&od, &rig, 0.0);
        assert!(app.leave_operation(&mut od, State::QuickStopActive));
        let v = app.next_command(&od, &rig, 0.0);
        assert!(v.abs() < u.abs() && v != 0.0, "ramping: {u} -> {v}");
    }

    #[test]
    fn the_option_codes_choose_the_reaction_to_a_lost_master() {
        let rig = Rig::default();
        let run = |abort: i64, quick: i64| {
            let (mut app, mut od) = enabled(&rig);
            od.set(od::ABORT_CONNECTION_OPTION, abort);
            od.set(od::QUICK_STOP_OPTION, quick);
            od.set(od::TARGET_VELOCITY, rig.target_rpm(44.0).into());
            app.next_command(&od, &rig, 0.0);
            let e = app.connection_abort(&mut od, Emcy::RPDO_TIMEOUT);
            assert_eq!(e.code, 0x8250, "the EMCY is due whatever the option");
            let mut states = vec![app.state];
            for _ in 0..20 {
                app.next_command(&od, &rig, 0.0);
                states.push(app.state);
            }
            states
        };
        use State::*;
        let s = run(1, 6);
        assert_eq!(
            (s[0], *s.last().unwrap()),
            (FaultReactionActive, Fault),
            "default: fault"
        );
        let s = run(2, 6);
        assert!(
            s.iter().all(|&x| x == SwitchOnDisabled),
            "disable voltage: {s:?}"
        );
        let s = run(3, 6);
        assert!(
            s.iter().all(|&x| x == QuickStopActive),
            "quick stop, held: {s:?}"
        );
        let s = run(3, 2);
        let end = s.iter().position(|&x| x == SwitchOnDisabled).unwrap();
        assert!(
            end >= 10 && s[..end].iter().all(|&x| x == QuickStopActive),
            "ramp first: {s:?}"
        );
        assert!(s[end..].iter().all(|&x| x == SwitchOnDisabled), "{s:?}");
        let s = run(3, 0);
        assert_eq!(
            &s[..2],
            &[QuickStopActive, SwitchOnDisabled],
            "0: off at once"
        );
        let s = run(0, 2);
        assert!(
            s.iter().all(|&x| x == OperationEnabled),
            "0: no action: {s:?}"
        );
    }
}
