//! The drive's application (CiA 402, mode 9 cyclic synchronous velocity): the device
//! control state machine, the synchronous RPDO latch and the velocity command it
//! hands to the mechanics.
//!
//! Timing (the one-sample delay of `sea_synth::sampled`): RPDO1 (controlword 0x6040 +
//! target velocity 0x60FF) is latched at the next SYNC; the command it sets is held from
//! that SYNC to the following one, so the samples sent at SYNC k+2 are the first to
//! show a target sent after the samples of SYNC k.

use sea_canopen::cia402::{self, STATUSWORD_REMOTE, STATUSWORD_TARGET_REACHED, State};
use sea_canopen::emcy::Emcy;
use sea_canopen::od::{self, Address};
use sea_canopen::pdo::DriveRpdo1;
use sea_canopen::sdo::AbortCode;
use sea_rig::Rig;

use crate::dictionary::{DEFAULT_QUICK_STOP_OPTION, Dictionary};

/// A fault reaction that no SYNC steps (SYNC-locked without SYNCs) is ended after this
/// much wall clock, s: the quick stop ramp at 0x6085's default takes 11.8 ms from full
/// speed.
pub const QUICK_STOP_S: f64 = 0.010;

/// The drive's own standstill window, motor rpm: within it, with the ramp at zero, the
/// drive has halted (its velocity window, as 0x606D would set).
pub const HALT_WINDOW_RPM: i32 = 10;

/// How long the velocity must stay in [`HALT_WINDOW_RPM`] to count as halted, ms (as
/// 0x606E would set).
pub const HALT_WINDOW_MS: f64 = 5.0;

/// What the drive does once a quick stop has brought the motor to rest, by its quick
/// stop option code 0x605A (CiA 402): 5 to 8 stay in Quick stop active; 1 to 4 transit
/// into Switch on disabled; 0 ("disable drive function") has already done so when the
/// quick stop began. The ramp is always 0x6085's here: the simulator has no slow down
/// ramp (0x6084, codes 1 and 5) nor current or voltage limit (3, 4, 7, 8) of its own.
/// Other values are manufacturer-specific: treated as the default.
pub fn state_after_halt(option_code: i64) -> State {
    match option_code {
        5..=8 => State::QuickStopActive,
        _ => State::SwitchOnDisabled,
    }
}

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
    /// The velocity reference of the current period, rad/s: the target in Operation
    /// enabled, the ramp in Quick stop active and Fault reaction active.
    reference: f64,
    /// The command held over the current period, rad/s (`reference + d`).
    command: f64,
    /// Consecutive periods within the halt window in Quick stop active.
    halt_periods: u32,
    /// Halted in Quick stop active: target reached (statusword bit 10).
    halted: bool,
}

impl DriveApp {
    /// A drive that has just booted: Not ready to switch on, which it leaves by itself
    /// for Switch on disabled once its boot-up is sent (see [`DriveApp::booted`]).
    pub fn new(_rig: &Rig) -> Self {
        Self {
            state: State::NotReadyToSwitchOn,
            controlword: 0,
            pending: None,
            reference: 0.0,
            command: 0.0,
            halt_periods: 0,
            halted: false,
        }
    }

    /// Initialisation done: Not ready to switch on -> Switch on disabled.
    pub fn booted(&mut self, od: &mut Dictionary) {
        if self.state == State::NotReadyToSwitchOn {
            self.state = State::SwitchOnDisabled;
        }
        self.publish(od);
    }

    /// The statusword 0x6041 (bit 10, target reached, in Quick stop active once halted).
    pub fn statusword(&self) -> u16 {
        let reached = if self.state == State::QuickStopActive && self.halted {
            STATUSWORD_TARGET_REACHED
        } else {
            0
        };
        self.state.statusword_bits() | STATUSWORD_REMOTE | reached
    }

    /// Whether the power stage drives the motor (Operation enabled, Quick stop active,
    /// Fault reaction active); otherwise the motor coasts
    /// ([`crate::physics::Mechanics::coast`]).
    pub fn powered(&self) -> bool {
        matches!(
            self.state,
            State::OperationEnabled | State::QuickStopActive | State::FaultReactionActive
        )
    }

    /// The quick stop option code 0x605A in force.
    fn quick_stop_option(od: &Dictionary) -> i64 {
        od.get(od::QUICK_STOP_OPTION)
            .unwrap_or(DEFAULT_QUICK_STOP_OPTION)
    }

    /// The quick stop ramp's decrease of the reference per period, rad/s at the winch:
    /// 0x6085 (motor rpm/s) over one period.
    fn quick_stop_step(od: &Dictionary, rig: &Rig) -> f64 {
        let rpm_s = od
            .get(od::QUICK_STOP_DECELERATION)
            .unwrap_or(rig.quick_stop.deceleration_rpm_s.into())
            .max(1) as f64;
        rig.omega_d_rad_s(rpm_s * rig.dt_s()).abs()
    }

    /// The drive has just entered Quick stop active: the ramp starts from the current
    /// reference, or, with option code 0 (disable drive function), the power stage goes
    /// off at once and the motor coasts.
    fn quick_stop_started(&mut self, od: &Dictionary) {
        self.halt_periods = 0;
        self.halted = false;
        if Self::quick_stop_option(od) == 0 {
            self.state = State::SwitchOnDisabled;
            self.reference = 0.0;
            self.command = 0.0;
        }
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
        if before != State::QuickStopActive && self.state == State::QuickStopActive {
            self.quick_stop_started(od);
        }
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
        } else if a == od::QUICK_STOP_DECELERATION && v <= 0 {
            // A quick stop must ramp down.
            return Err(AbortCode::INVALID_VALUE);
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
    /// the target 0x60FF as `omega_d` saturated at `omega_max`; in Quick stop active and
    /// Fault reaction active, the reference ramps to zero at 0x6085 (the fault reaction
    /// ends in Fault once it is zero: fault reaction option code 2, CiA 402's default);
    /// the input disturbance `d` is added wherever the velocity loop runs. Unpowered,
    /// zero (the motor coasts).
    pub fn next_command(&mut self, od: &Dictionary, rig: &Rig, d: f64) -> f64 {
        let csv = od.get(od::MODES_OF_OPERATION_DISPLAY) == Some(od::MODE_CSV.into());
        self.reference = match self.state {
            State::OperationEnabled if csv => {
                let target = od.get(od::TARGET_VELOCITY).unwrap_or(0) as f64;
                let w = rig.plant.omega_max_rad_s;
                rig.omega_d_rad_s(target).clamp(-w, w)
            }
            State::QuickStopActive | State::FaultReactionActive => {
                let step = Self::quick_stop_step(od, rig);
                self.reference - self.reference.clamp(-step, step)
            }
            _ => 0.0,
        };
        if self.state == State::FaultReactionActive && self.reference == 0.0 {
            self.state = State::Fault;
        }
        self.command = match self.state {
            State::OperationEnabled if csv => self.reference + d,
            State::QuickStopActive | State::FaultReactionActive => self.reference + d,
            _ => 0.0,
        };
        self.command
    }

    /// The motor's rate at this sample, rad/s at the winch: in Quick stop active with the
    /// ramp at zero, [`HALT_WINDOW_MS`] within [`HALT_WINDOW_RPM`] is halted, which sets
    /// target reached (bit 10) and, by 0x605A ([`state_after_halt`]), may end the quick
    /// stop in Switch on disabled.
    pub fn observe(&mut self, od: &mut Dictionary, rig: &Rig, motor_rate_rad_s: f64) {
        if self.state != State::QuickStopActive {
            self.halt_periods = 0;
            self.halted = false;
            return;
        }
        let in_window = self.reference == 0.0
            && rig.motor_rpm(motor_rate_rad_s).unsigned_abs() <= HALT_WINDOW_RPM.unsigned_abs();
        self.halt_periods = if in_window { self.halt_periods + 1 } else { 0 };
        let need = (HALT_WINDOW_MS * 1e-3 * rig.rate_hz).ceil().max(1.0) as u32;
        if self.halt_periods >= need && !self.halted {
            self.halted = true;
            self.state = state_after_halt(Self::quick_stop_option(od));
            self.publish(od);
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
                self.quick_stop_started(od);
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
                self.reference = 0.0;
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
            self.reference = 0.0;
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
        if to == State::QuickStopActive {
            self.quick_stop_started(od);
        } else {
            self.reference = 0.0;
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
        self.reference = 0.0;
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
            self.quick_stop_started(od);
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

    /// Periods of the quick stop ramp from `omega_rad_s` at the dictionary's 0x6085.
    fn ramp_periods(od: &Dictionary, rig: &Rig, omega_rad_s: f64) -> usize {
        (omega_rad_s / DriveApp::quick_stop_step(od, rig)).ceil() as usize
    }

    #[test]
    fn quick_stop_ramps_at_0x6085_then_reports_target_reached() {
        let rig = Rig::default();
        let (mut app, mut od) = enabled(&rig);
        // 100,000 motor rpm/s: 44 rad/s at the winch (5,882 rpm) takes 58.8 ms.
        od.set(od::QUICK_STOP_DECELERATION, 100_000);
        let full = rig.plant.omega_max_rad_s;
        od.set(od::TARGET_VELOCITY, rig.target_rpm(full).into());
        app.next_command(&od, &rig, 0.0);
        app.apply_controlword(&mut od, Controlword::QUICK_STOP);
        assert_eq!(app.state, State::QuickStopActive);
        let periods = ramp_periods(&od, &rig, rig.omega_d_rad_s(rig.target_rpm(full).into()));
        assert_eq!(periods, 59);
        let step = rig.omega_d_rad_s(100.0).abs();
        let mut prev = app.command();
        for k in 0..periods {
            let u = app.next_command(&od, &rig, 0.0);
            assert!(
                (prev - u - step).abs() < 1e-9 || (k == periods - 1 && u == 0.0),
                "period {k}: {prev} -> {u}"
            );
            assert_eq!(
                app.statusword() & STATUSWORD_TARGET_REACHED,
                0,
                "still ramping"
            );
            prev = u;
        }
        assert_eq!(app.command(), 0.0);
        // Target reached (bit 10) only once the motor itself is within the halt window
        // for its time; a motor still turning at 20 rpm is not halted.
        let window = (HALT_WINDOW_MS * 1e-3 * rig.rate_hz).ceil() as usize;
        for _ in 0..3 * window {
            app.observe(&mut od, &rig, rig.phi_m_rate_rad_s(20.0));
        }
        assert_eq!(app.statusword() & STATUSWORD_TARGET_REACHED, 0);
        app.apply_controlword(&mut od, Controlword::ENABLE_OPERATION);
        assert_eq!(app.state, State::QuickStopActive, "until disable voltage");
        for k in 0..window {
            assert_eq!(app.state, State::QuickStopActive, "halted early, at {k}");
            app.observe(&mut od, &rig, rig.phi_m_rate_rad_s(3.0));
        }
        // Without 0x605A the drive acts on CiA 402's default, code 2: at rest it
        // transits into Switch on disabled by itself.
        assert_eq!(app.state, State::SwitchOnDisabled);
        assert!(!app.powered());
    }

    /// With the paper's velocity loop, a quick stop from the velocity limit at 0x6085's
    /// default comes to rest (the drive's halt window) well within the master's default
    /// quick-stop timeout: the margin covers the loop's settling after the ramp.
    #[test]
    fn a_quick_stop_from_full_speed_halts_within_the_masters_timeout() {
        use crate::physics::{DriveModel, Mechanics};
        let rig = Rig::default();
        let (mut app, mut od) = enabled(&rig);
        let model = DriveModel::new(&rig.plant).unwrap();
        let mut mech = Mechanics::new(&model, rig.dt_s(), 0.0).unwrap();
        let full = rig.plant.omega_max_rad_s;
        od.set(od::TARGET_VELOCITY, rig.target_rpm(full).into());
        for _ in 0..1000 {
            mech.step(app.command());
            app.next_command(&od, &rig, 0.0);
        }
        let v0 = rig.motor_rpm(mech.sample().motor_rate_rad_s);
        assert!(v0.unsigned_abs() > 5800, "{v0} rpm");
        app.apply_controlword(&mut od, Controlword::QUICK_STOP);
        let mut periods = 0;
        while app.state == State::QuickStopActive {
            mech.step(app.command());
            app.next_command(&od, &rig, 0.0);
            app.observe(&mut od, &rig, mech.sample().motor_rate_rad_s);
            periods += 1;
            assert!(periods < 1000, "never halted");
        }
        let timeout_ms = rig.quick_stop.timeout_ms(f64::from(v0));
        let halted_ms = periods as f64 * rig.dt_s() * 1e3;
        println!("from {v0} rpm: halted after {halted_ms} ms; timeout {timeout_ms} ms");
        assert_eq!(app.state, State::SwitchOnDisabled);
        assert!(
            halted_ms < 0.75 * timeout_ms,
            "halted after {halted_ms} ms, timeout {timeout_ms} ms"
        );
        assert!(rig.motor_rpm(mech.sample().motor_rate_rad_s).abs() <= HALT_WINDOW_RPM);
    }

    #[test]
    fn the_quick_stop_option_code_decides_where_a_halted_drive_goes() {
        assert_eq!(
            state_after_halt(DEFAULT_QUICK_STOP_OPTION),
            State::SwitchOnDisabled
        );
        for code in 1..=4 {
            assert_eq!(state_after_halt(code), State::SwitchOnDisabled, "{code}");
        }
        for code in 5..=8 {
            assert_eq!(state_after_halt(code), State::QuickStopActive, "{code}");
        }
        // A drive that stays in Quick stop active reports target reached.
        let rig = Rig::default();
        let (mut app, mut od) = enabled(&rig);
        app.apply_controlword(&mut od, Controlword::QUICK_STOP);
        app.halted = true;
        assert_eq!(
            app.statusword() & 0x046F,
            STATUSWORD_TARGET_REACHED | State::QuickStopActive.statusword_bits() & 0x6F
        );
        assert_eq!(
            State::from_statusword(app.statusword()),
            Some(State::QuickStopActive)
        );
    }

    #[test]
    fn the_power_stage_and_the_deceleration_objects() {
        let rig = Rig::default();
        let (mut app, mut od) = enabled(&rig);
        assert!(app.powered());
        let mut emcy = None;
        assert_eq!(
            app.on_write(&mut od, od::QUICK_STOP_DECELERATION, 0, &mut emcy),
            Err(AbortCode::INVALID_VALUE)
        );
        assert_eq!(
            od.get(od::QUICK_STOP_DECELERATION),
            Some(rig.quick_stop.deceleration_rpm_s.into())
        );
        app.apply_controlword(&mut od, Controlword::QUICK_STOP);
        assert!(app.powered(), "a quick stop ramps with the power on");
        app.apply_controlword(&mut od, Controlword::DISABLE_VOLTAGE);
        assert!(!app.powered(), "transition 12: power off");
        // A disturbance acts while the velocity loop runs: the ramp ends at d, not 0.
        let (mut app, mut od) = enabled(&rig);
        app.apply_controlword(&mut od, Controlword::QUICK_STOP);
        for _ in 0..100 {
            app.next_command(&od, &rig, 0.5);
        }
        assert_eq!(app.command(), 0.5);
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
        // The ramp at 0x6085's default takes 12 periods from full speed.
        let periods = ramp_periods(&od, &rig, app.command().abs());
        assert_eq!(periods, 12);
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
                // The motor follows the ramp exactly here: at rest once it is at zero.
                let rate = app.command();
                app.observe(&mut od, &rig, rate);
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
        assert!(
            s.iter().all(|&x| x == SwitchOnDisabled),
            "0: off at once: {s:?}"
        );
        let s = run(0, 2);
        assert!(
            s.iter().all(|&x| x == OperationEnabled),
            "0: no action: {s:?}"
        );
    }
}
