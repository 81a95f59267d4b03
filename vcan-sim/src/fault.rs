//! Fault injection: what can go wrong on the rig's bus and in its nodes, on demand, so
//! that the driver's supervisor can be tested against each fault.
//!
//! An [`Injection`] is one fault: a [`BusFault`] (what happens to the frames on the
//! wire: drop, burst, delay, duplicate, corrupt, flood, slow), a [`NodeFault`] (what a
//! node does: heartbeat, emcy, fault, leave, glitch), or `clear`. [`Faults`] keeps the
//! lasting bus faults and applies them to the TPDOs; the simulator applies the node
//! faults to its nodes. A [`ScheduledFault`] is an injection with a [`Trigger`] (at once,
//! at the N-th SYNC, or at a motion time). Both parse from one text syntax, shared by
//! `vcan-sim --fault SPEC` and the control socket ([`crate::control`]):
//!
//! ```text
//! SPEC    = FAULT [ "@" TRIGGER ]            words separated by ':' or spaces
//! TRIGGER = sync:N                           at the N-th SYNC received (1 = the first)
//!         | t:S                              at motion time S s (from the enable)
//! FAULT   = drop RATE                        drop each TPDO with probability RATE (0..1; 0 ends)
//!         | burst N                          drop every TPDO of the next N SYNCs
//!         | delay NODE N                     send NODE's TPDOs N SYNCs late (0 ends)
//!         | duplicate N                      send every TPDO of the next N SYNCs twice
//!         | corrupt dlc|payload [N]          TPDOs of the next N SYNCs (default 1) one byte
//!                                            short, or with random bytes
//!         | flood FRAMES [N]                 FRAMES frames with unused COB-IDs at each of the
//!                                            next N SYNCs (default 1)
//!         | heartbeat NODE on|off            stop or resume NODE's heartbeat
//!         | emcy NODE CODE                   an EMCY from NODE (CODE 0x2310 or decimal)
//!         | fault CODE                       the drive faults with EMCY CODE
//!         | leave [switch-on-disabled|quick-stop]   the drive falls out of Operation enabled
//!         | glitch UM [N]                    the encoder reports UM um off for N SYNCs (default 1)
//!         | slow MS                          sleep MS ms before answering each SYNC (0 ends)
//!         | clear                            end every fault above that lasts
//! NODE    = drive | encoder
//! ```
//!
//! The TPDO faults act on the TPDOs the simulator sends at each SYNC (drive TPDO1,
//! TPDO2, encoder TPDO1), in this order: the glitch changes the encoder's value, then a
//! TPDO is dropped (burst, then rate), corrupted, duplicated, and held back (delay). The
//! random choices (drop rate, payloads, flood ids) come from their own generator seeded
//! from `--seed`, so a SYNC-locked run with `@sync:` triggers is the same every time.
//!
//! Not injectable: CAN error frames, error passive and bus-off. The [`sea_canopen::bus::Bus`]
//! trait sends data frames only and the in-memory bus has no error path; on SocketCAN
//! (vcan or a real controller) a raw socket cannot transmit an error frame either: error
//! frames are made by the CAN controller's driver from the controller's error state, and
//! vcan has no controller. On the rig: disconnect the bus or remove the terminator; on
//! a test host, a real CAN adapter with `ip link set can0 type can ... ` and a shorted bus.

use std::collections::VecDeque;
use std::fmt;
use std::str::FromStr;
use std::time::Duration;

use sea_canopen::cia402::State;
use sea_canopen::emcy::Emcy;
use sea_canopen::frame::Frame;
use serde::Serialize;

use crate::drive::error_register_bits;
use crate::node::NodeRole;
use sea_synth::rng::SplitMix64;

/// The syntax of a fault, for error messages and `--help`.
pub const SYNTAX: &str = "drop RATE | burst N | delay NODE N | duplicate N | corrupt dlc|payload [N] | flood FRAMES [N] | heartbeat NODE on|off | emcy NODE CODE | fault CODE | leave [switch-on-disabled|quick-stop] | glitch UM [N] | slow MS | clear, then optionally @sync:N or @t:S; NODE is drive or encoder; words separated by ':' or spaces";

/// COB-IDs of the flood: 0x101..=0x17F, which the CANopen predefined connection set
/// leaves unused (between TIME 0x100 and the first TPDO 0x181).
pub const FLOOD_IDS: std::ops::RangeInclusive<u16> = 0x101..=0x17F;

/// How a TPDO is corrupted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Corruption {
    /// One byte short (a wrong DLC; the receiver must refuse the PDO).
    Dlc,
    /// The right length with random bytes.
    Payload,
}

/// Where the drive goes when it falls out of Operation enabled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LeaveTo {
    /// Switch on disabled: the power stage is off at once.
    SwitchOnDisabled,
    /// Quick stop active: the quick-stop ramp, then held at zero.
    QuickStop,
}

impl LeaveTo {
    /// The CiA 402 state.
    pub fn state(self) -> State {
        match self {
            Self::SwitchOnDisabled => State::SwitchOnDisabled,
            Self::QuickStop => State::QuickStopActive,
        }
    }
}

/// Something injected into a running simulator (through a
/// [`crate::simulator::SimHandle`], `--fault` or the control socket): a fault of the
/// bus, a fault of a node, or the end of every lasting one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Injection {
    /// What happens to the frames on the wire.
    Bus(BusFault),
    /// What a node does.
    Node(NodeFault),
    /// End every lasting fault: drop rate 0, no burst, delay, duplicate, corruption,
    /// flood, glitch or slowness, both heartbeats on.
    Clear,
}

impl From<BusFault> for Injection {
    fn from(f: BusFault) -> Self {
        Self::Bus(f)
    }
}

impl From<NodeFault> for Injection {
    fn from(f: NodeFault) -> Self {
        Self::Node(f)
    }
}

/// A fault of the bus: what happens to the TPDOs on their way to the driver (dropped,
/// corrupted, duplicated, late) and the frames added to them. The nodes do not know.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BusFault {
    /// Drop each TPDO with probability `rate` (0 ends it).
    DropRate {
        /// Probability in 0..=1.
        rate: f64,
    },
    /// Drop every TPDO of the next `cycles` SYNCs.
    DropBurst {
        /// SYNCs.
        cycles: u32,
    },
    /// Hold `node`'s TPDOs back for `cycles` SYNC periods: each goes out `cycles` SYNCs
    /// late, with the stale values of its own SYNC (the first `cycles` SYNCs get none).
    /// 0 ends it; what is held goes out at the next SYNC.
    Delay {
        /// Whose TPDOs.
        node: NodeRole,
        /// Latency in SYNC periods.
        cycles: u32,
    },
    /// Send every TPDO of the next `cycles` SYNCs twice.
    Duplicate {
        /// SYNCs.
        cycles: u32,
    },
    /// Corrupt every TPDO of the next `cycles` SYNCs.
    Corrupt {
        /// How.
        kind: Corruption,
        /// SYNCs.
        cycles: u32,
    },
    /// Send `frames` frames with unused COB-IDs ([`FLOOD_IDS`], random length and bytes)
    /// after the TPDOs of each of the next `cycles` SYNCs.
    Flood {
        /// Frames per SYNC.
        frames: u32,
        /// SYNCs.
        cycles: u32,
    },
    /// Sleep `ms` before answering each SYNC, so that the TPDOs arrive late (0 ends it).
    /// The drive's watchdogs do not count this time.
    Slow {
        /// Milliseconds.
        ms: u32,
    },
}

/// A fault of a node: something the drive or the encoder does (or stops doing) by
/// itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NodeFault {
    /// Send an EMCY from a node, changing nothing else.
    Emcy {
        /// The sender.
        node: NodeRole,
        /// The message.
        emcy: Emcy,
    },
    /// The drive faults with this EMCY error code: it stops, enters Fault, sets its
    /// error register 0x1001 and sends the EMCY.
    DriveFault {
        /// The EMCY error code (e.g. [`Emcy::OVERCURRENT`]).
        code: u16,
    },
    /// Stop (`on = false`) or resume a node's heartbeat; the node goes on otherwise.
    Heartbeat {
        /// Whose.
        node: NodeRole,
        /// Whether it is sent.
        on: bool,
    },
    /// The drive falls out of Operation enabled without a command (ignored in any other
    /// state).
    LeaveOperation {
        /// To which state.
        to: LeaveTo,
    },
    /// The encoder reports its position `um` off for the next `cycles` SYNCs (its TPDO
    /// only; the hand does not move).
    Glitch {
        /// Offset, um.
        um: i32,
        /// SYNCs.
        cycles: u32,
    },
}

/// When an injection acts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Trigger {
    /// At once (within one poll of the simulator, 10 ms).
    Now,
    /// At the N-th SYNC received since the simulator started (1: the first), before
    /// that SYNC's TPDOs are sent.
    Sync(u64),
    /// At the first period whose motion time (from the first step in Operation enabled)
    /// is at least this many seconds.
    MotionTime(f64),
}

/// An injection and when it acts: the value of `--fault`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScheduledFault {
    /// What.
    pub injection: Injection,
    /// When.
    pub at: Trigger,
}

/// A fault specification that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("fault `{spec}`: {reason}")]
pub struct ParseFaultError {
    /// The text given.
    pub spec: String,
    /// What is wrong and what to write instead.
    pub reason: String,
}

fn number<T: FromStr>(what: &str, s: Option<&str>, expect: &str) -> Result<T, String> {
    let s = s.ok_or_else(|| format!("missing {what} ({expect})"))?;
    s.parse()
        .map_err(|_| format!("{what} must be {expect}, got `{s}`"))
}

fn cycles(s: Option<&str>, default: Option<u32>) -> Result<u32, String> {
    let n = match (s, default) {
        (None, Some(d)) => d,
        (s, _) => number("the number of SYNCs N", s, "a whole number >= 1")?,
    };
    if n == 0 {
        return Err("the number of SYNCs N must be at least 1".into());
    }
    Ok(n)
}

fn node(s: Option<&str>) -> Result<NodeRole, String> {
    match s {
        Some("drive") => Ok(NodeRole::Drive),
        Some("encoder") => Ok(NodeRole::Encoder),
        Some(s) => Err(format!("the node must be `drive` or `encoder`, got `{s}`")),
        None => Err("missing the node (`drive` or `encoder`)".into()),
    }
}

fn code(s: Option<&str>) -> Result<u16, String> {
    let s = s.ok_or("missing the EMCY error code (e.g. 0x2310)")?;
    let v = match s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
        Some(hex) => u16::from_str_radix(hex, 16),
        None => s.parse(),
    };
    v.map_err(|_| format!("the EMCY code must be 16 bits, hex (0x2310) or decimal, got `{s}`"))
}

impl Injection {
    /// Parses the words of a fault (`["burst", "5"]`).
    fn from_words(w: &[&str]) -> Result<Self, String> {
        let arg = |i: usize| w.get(i).copied();
        let kind = arg(0).ok_or_else(|| format!("empty; write one of: {SYNTAX}"))?;
        let (max_args, i): (usize, Injection) = match kind {
            "drop" => {
                let rate: f64 = number("the drop rate", arg(1), "a number in 0..1")?;
                if !(0.0..=1.0).contains(&rate) {
                    return Err(format!("the drop rate must be in 0..1, got {rate}"));
                }
                (2, BusFault::DropRate { rate }.into())
            }
            "burst" | "drop-burst" => (
                2,
                BusFault::DropBurst {
                    cycles: cycles(arg(1), None)?,
                }
                .into(),
            ),
            "delay" => (
                3,
                BusFault::Delay {
                    node: node(arg(1))?,
                    cycles: number("the delay in SYNCs", arg(2), "a whole number >= 0")?,
                }
                .into(),
            ),
            "duplicate" => (
                2,
                BusFault::Duplicate {
                    cycles: cycles(arg(1), None)?,
                }
                .into(),
            ),
            "corrupt" => {
                let kind = match arg(1) {
                    Some("dlc") => Corruption::Dlc,
                    Some("payload") => Corruption::Payload,
                    other => {
                        return Err(format!(
                            "corrupt what: `dlc` (one byte short) or `payload` (random bytes), got {other:?}"
                        ));
                    }
                };
                (
                    3,
                    BusFault::Corrupt {
                        kind,
                        cycles: cycles(arg(2), Some(1))?,
                    }
                    .into(),
                )
            }
            "flood" => {
                let frames: u32 = number("the frames per SYNC", arg(1), "a whole number >= 1")?;
                if frames == 0 {
                    return Err("the frames per SYNC must be at least 1".into());
                }
                (
                    3,
                    BusFault::Flood {
                        frames,
                        cycles: cycles(arg(2), Some(1))?,
                    }
                    .into(),
                )
            }
            "heartbeat" => {
                let node = node(arg(1))?;
                let on = match arg(2) {
                    Some("on") => true,
                    Some("off") => false,
                    other => {
                        return Err(format!("heartbeat {{drive|encoder}} on|off, got {other:?}"));
                    }
                };
                (3, NodeFault::Heartbeat { node, on }.into())
            }
            "emcy" => {
                let node = node(arg(1))?;
                let code = code(arg(2))?;
                let emcy = Emcy {
                    code,
                    register: error_register_bits(code),
                    vendor: [0; 5],
                };
                (3, NodeFault::Emcy { node, emcy }.into())
            }
            "fault" => (
                2,
                NodeFault::DriveFault {
                    code: code(arg(1))?,
                }
                .into(),
            ),
            "leave" | "leave-operation" => {
                let to = match arg(1) {
                    None | Some("switch-on-disabled") => LeaveTo::SwitchOnDisabled,
                    Some("quick-stop") => LeaveTo::QuickStop,
                    Some(s) => {
                        return Err(format!(
                            "leave to `switch-on-disabled` (default) or `quick-stop`, got `{s}`"
                        ));
                    }
                };
                (2, NodeFault::LeaveOperation { to }.into())
            }
            "glitch" => (
                3,
                NodeFault::Glitch {
                    um: number("the glitch", arg(1), "a whole number of um")?,
                    cycles: cycles(arg(2), Some(1))?,
                }
                .into(),
            ),
            "slow" => (
                2,
                BusFault::Slow {
                    ms: number("the delay before each SYNC", arg(1), "whole ms >= 0")?,
                }
                .into(),
            ),
            "clear" => (1, Injection::Clear),
            "error-frame" | "error-frames" | "bus-off" | "error-passive" => {
                return Err(
                    "error frames, error passive and bus-off cannot be injected: the bus interface sends data frames only, the in-memory bus has no error path, and a SocketCAN raw socket cannot transmit error frames (the CAN controller makes them; vcan has none). On the rig: disconnect the bus or remove its terminator"
                        .into(),
                );
            }
            other => return Err(format!("unknown fault `{other}`; write one of: {SYNTAX}")),
        };
        if w.len() > max_args {
            return Err(format!(
                "too many words after `{kind}`: `{}`",
                w[max_args..].join(" ")
            ));
        }
        Ok(i)
    }
}

impl FromStr for Trigger {
    type Err = ParseFaultError;

    /// `sync:N` or `t:S` (what follows `@`).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = |reason: String| ParseFaultError {
            spec: format!("@{s}"),
            reason,
        };
        let (kind, v) = s.trim().split_once(':').ok_or_else(|| {
            err("a trigger is `sync:N` (the N-th SYNC) or `t:S` (motion time in s)".into())
        })?;
        match kind.trim() {
            "sync" => {
                let n: u64 = number("the SYNC number", Some(v.trim()), "a whole number >= 1")
                    .map_err(err)?;
                if n == 0 {
                    return Err(err("SYNCs are counted from 1".into()));
                }
                Ok(Self::Sync(n))
            }
            "t" => {
                let t: f64 =
                    number("the motion time", Some(v.trim()), "seconds >= 0").map_err(err)?;
                if !(t.is_finite() && t >= 0.0) {
                    return Err(err(format!("the motion time must be >= 0 s, got {t}")));
                }
                Ok(Self::MotionTime(t))
            }
            k => Err(err(format!(
                "unknown trigger `{k}`: `sync:N` (the N-th SYNC) or `t:S` (motion time in s)"
            ))),
        }
    }
}

impl FromStr for ScheduledFault {
    type Err = ParseFaultError;

    /// `FAULT[@TRIGGER]` (see the module docs), e.g. `burst:5@sync:2000`, `drop 0.01`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (head, at) = match s.split_once('@') {
            Some((h, t)) => (h, t.parse()?),
            None => (s, Trigger::Now),
        };
        let words: Vec<&str> = head
            .split(|c: char| c == ':' || c.is_whitespace())
            .filter(|w| !w.is_empty())
            .collect();
        let injection = Injection::from_words(&words).map_err(|reason| ParseFaultError {
            spec: s.trim().to_string(),
            reason,
        })?;
        Ok(Self { injection, at })
    }
}

impl FromStr for Injection {
    type Err = ParseFaultError;

    /// A fault without trigger (`glitch:5000`).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let f: ScheduledFault = s.parse()?;
        if f.at != Trigger::Now {
            return Err(ParseFaultError {
                spec: s.to_string(),
                reason: "a trigger (`@...`) is not allowed here".into(),
            });
        }
        Ok(f.injection)
    }
}

impl fmt::Display for Injection {
    /// The syntax it parses from.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Bus(b) => b.fmt(f),
            Self::Node(n) => n.fmt(f),
            Self::Clear => f.write_str("clear"),
        }
    }
}

impl fmt::Display for BusFault {
    /// The syntax it parses from.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::DropRate { rate } => write!(f, "drop:{rate}"),
            Self::DropBurst { cycles } => write!(f, "burst:{cycles}"),
            Self::Delay { node, cycles } => write!(f, "delay:{node}:{cycles}"),
            Self::Duplicate { cycles } => write!(f, "duplicate:{cycles}"),
            Self::Corrupt { kind, cycles } => {
                let k = match kind {
                    Corruption::Dlc => "dlc",
                    Corruption::Payload => "payload",
                };
                write!(f, "corrupt:{k}:{cycles}")
            }
            Self::Flood { frames, cycles } => write!(f, "flood:{frames}:{cycles}"),
            Self::Slow { ms } => write!(f, "slow:{ms}"),
        }
    }
}

impl fmt::Display for NodeFault {
    /// The syntax it parses from.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Emcy { node, emcy } => write!(f, "emcy:{node}:{:#06x}", emcy.code),
            Self::DriveFault { code } => write!(f, "fault:{code:#06x}"),
            Self::Heartbeat { node, on } => {
                write!(f, "heartbeat:{node}:{}", if on { "on" } else { "off" })
            }
            Self::LeaveOperation { to } => write!(
                f,
                "leave:{}",
                match to {
                    LeaveTo::SwitchOnDisabled => "switch-on-disabled",
                    LeaveTo::QuickStop => "quick-stop",
                }
            ),
            Self::Glitch { um, cycles } => write!(f, "glitch:{um}:{cycles}"),
        }
    }
}

impl fmt::Display for ScheduledFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.injection)?;
        match self.at {
            Trigger::Now => Ok(()),
            Trigger::Sync(n) => write!(f, "@sync:{n}"),
            Trigger::MotionTime(t) => write!(f, "@t:{t}"),
        }
    }
}

/// What the TPDO faults did over a run.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct FaultCounts {
    /// Injections that acted (scheduled ones when their trigger came).
    pub injections: u64,
    /// TPDOs dropped (burst and rate).
    pub dropped: u64,
    /// TPDOs corrupted.
    pub corrupted: u64,
    /// Extra copies of TPDOs sent.
    pub duplicated: u64,
    /// TPDOs held back by a delay.
    pub delayed: u64,
    /// Frames of floods.
    pub flood_frames: u64,
    /// SYNCs answered late by `slow`.
    pub slowed_syncs: u64,
}

impl FaultCounts {
    /// Whether nothing was injected.
    pub fn is_empty(&self) -> bool {
        *self == Self::default()
    }
}

fn index(role: NodeRole) -> usize {
    match role {
        NodeRole::Drive => 0,
        NodeRole::Encoder => 1,
    }
}

/// The faults scheduled in a running simulator and still to come, and its lasting bus
/// faults (the node faults are the simulator's to apply).
#[derive(Debug, Clone)]
pub struct Faults {
    rng: SplitMix64,
    scheduled: Vec<ScheduledFault>,
    drop_rate: f64,
    burst: u32,
    duplicate: u32,
    corrupt: Option<(Corruption, u32)>,
    flood: (u32, u32),
    delay: [u32; 2],
    held: [VecDeque<(u64, Frame)>; 2],
    slow: Duration,
    /// What they did.
    pub counts: FaultCounts,
}

impl Faults {
    /// No fault; the random choices drawn from a generator seeded from `seed` (a stream
    /// apart from the encoder noise's).
    pub fn new(seed: u64) -> Self {
        Self {
            rng: SplitMix64::new(seed ^ 0xFA17_FA17_FA17_FA17),
            scheduled: Vec::new(),
            drop_rate: 0.0,
            burst: 0,
            duplicate: 0,
            corrupt: None,
            flood: (0, 0),
            delay: [0; 2],
            held: [VecDeque::new(), VecDeque::new()],
            slow: Duration::ZERO,
            counts: FaultCounts::default(),
        }
    }

    /// Keeps `f` until its trigger.
    pub fn schedule(&mut self, f: ScheduledFault) {
        self.scheduled.push(f);
    }

    /// Removes and returns, in the order they were scheduled, the faults due at SYNC
    /// count `syncs` and motion time `motion_s` (`None` before the enable).
    pub fn due(&mut self, syncs: u64, motion_s: Option<f64>) -> Vec<Injection> {
        let mut out = Vec::new();
        self.scheduled.retain(|f| {
            let due = match f.at {
                Trigger::Now => true,
                Trigger::Sync(n) => syncs >= n,
                Trigger::MotionTime(t) => motion_s.is_some_and(|m| m >= t - 1e-9),
            };
            if due {
                out.push(f.injection);
            }
            !due
        });
        out
    }

    /// Sets a lasting bus fault.
    pub fn set(&mut self, f: BusFault) {
        match f {
            BusFault::DropRate { rate } => self.drop_rate = rate,
            BusFault::DropBurst { cycles } => self.burst = cycles,
            BusFault::Delay { node, cycles } => self.delay[index(node)] = cycles,
            BusFault::Duplicate { cycles } => self.duplicate = cycles,
            BusFault::Corrupt { kind, cycles } => self.corrupt = Some((kind, cycles)),
            BusFault::Flood { frames, cycles } => self.flood = (frames, cycles),
            BusFault::Slow { ms } => self.slow = Duration::from_millis(ms.into()),
        }
    }

    /// Ends every lasting bus fault; keeps the scheduled faults and the counts.
    pub fn clear(&mut self) {
        let (rng, scheduled, counts) = (
            self.rng.clone(),
            std::mem::take(&mut self.scheduled),
            std::mem::take(&mut self.counts),
        );
        let held = std::mem::take(&mut self.held);
        *self = Self {
            rng,
            scheduled,
            counts,
            ..Self::new(0)
        };
        // What a delay held goes out at the next SYNC.
        self.held = held;
    }

    /// How long to sleep before answering a SYNC.
    pub fn slow(&self) -> Duration {
        self.slow
    }

    fn corrupt_frame(&mut self, kind: Corruption, f: Frame) -> Frame {
        let d = f.data();
        match kind {
            Corruption::Dlc => Frame::new(f.id(), &d[..d.len().saturating_sub(1)]),
            Corruption::Payload => {
                let mut b = [0u8; 8];
                b[..d.len()].copy_from_slice(&self.rng.next_u64().to_le_bytes()[..d.len()]);
                Frame::new(f.id(), &b[..d.len()])
            }
        }
        .expect("a valid frame shortened or refilled")
    }

    /// The frames to send at SYNC number `sync` for the TPDOs `tpdos` of this SYNC (in
    /// their order, each with its node): the faults applied, what a delay releases now
    /// first, the flood last. Counts this SYNC off the faults that last N SYNCs.
    pub fn tpdos(&mut self, sync: u64, tpdos: &[(NodeRole, Frame)], out: &mut Vec<Frame>) {
        for n in 0..2 {
            while let Some(&(release, f)) = self.held[n].front() {
                if self.delay[n] > 0 && release > sync {
                    break;
                }
                self.held[n].pop_front();
                out.push(f);
            }
        }
        for &(node, f) in tpdos {
            if self.burst > 0 || (self.drop_rate > 0.0 && self.rng.uniform() < self.drop_rate) {
                self.counts.dropped += 1;
                continue;
            }
            let f = match self.corrupt {
                Some((kind, n)) if n > 0 => {
                    self.counts.corrupted += 1;
                    self.corrupt_frame(kind, f)
                }
                _ => f,
            };
            let copies = if self.duplicate > 0 {
                self.counts.duplicated += 1;
                2
            } else {
                1
            };
            let n = index(node);
            for _ in 0..copies {
                if self.delay[n] > 0 {
                    self.counts.delayed += 1;
                    self.held[n].push_back((sync + u64::from(self.delay[n]), f));
                } else {
                    out.push(f);
                }
            }
        }
        if self.flood.1 > 0 {
            for _ in 0..self.flood.0 {
                let r = self.rng.next_u64();
                let span = u64::from(FLOOD_IDS.end() - FLOOD_IDS.start() + 1);
                let id = FLOOD_IDS.start() + (r % span) as u16;
                let len = ((r >> 16) % 9) as usize;
                let bytes = self.rng.next_u64().to_le_bytes();
                out.push(Frame::new(id, &bytes[..len]).expect("flood ids are 11-bit"));
                self.counts.flood_frames += 1;
            }
        }
        for left in [&mut self.burst, &mut self.duplicate, &mut self.flood.1] {
            *left = left.saturating_sub(1);
        }
        if let Some((_, n)) = &mut self.corrupt {
            *n = n.saturating_sub(1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<ScheduledFault, String> {
        s.parse::<ScheduledFault>().map_err(|e| e.to_string())
    }

    fn now(i: Injection) -> Result<ScheduledFault, String> {
        Ok(ScheduledFault {
            injection: i,
            at: Trigger::Now,
        })
    }

    #[test]
    fn every_fault_parses_from_flags_and_commands() {
        use BusFault::*;
        use NodeFault::{DriveFault, Glitch, Heartbeat, LeaveOperation};
        let cases: [(&str, Injection); 17] = [
            ("drop:0.01", DropRate { rate: 0.01 }.into()),
            ("burst:5", DropBurst { cycles: 5 }.into()),
            ("drop-burst 5", DropBurst { cycles: 5 }.into()),
            (
                "delay:encoder:3",
                Delay {
                    node: NodeRole::Encoder,
                    cycles: 3,
                }
                .into(),
            ),
            ("duplicate:2", Duplicate { cycles: 2 }.into()),
            (
                "corrupt:dlc",
                Corrupt {
                    kind: Corruption::Dlc,
                    cycles: 1,
                }
                .into(),
            ),
            (
                "corrupt payload 4",
                Corrupt {
                    kind: Corruption::Payload,
                    cycles: 4,
                }
                .into(),
            ),
            (
                "flood:50",
                Flood {
                    frames: 50,
                    cycles: 1,
                }
                .into(),
            ),
            (
                "heartbeat drive off",
                Heartbeat {
                    node: NodeRole::Drive,
                    on: false,
                }
                .into(),
            ),
            (
                "emcy drive 0x2310",
                NodeFault::Emcy {
                    node: NodeRole::Drive,
                    emcy: Emcy {
                        code: 0x2310,
                        register: 0x03,
                        vendor: [0; 5],
                    },
                }
                .into(),
            ),
            ("fault:33296", DriveFault { code: 0x8210 }.into()),
            (
                "leave-operation",
                LeaveOperation {
                    to: LeaveTo::SwitchOnDisabled,
                }
                .into(),
            ),
            (
                "leave:quick-stop",
                LeaveOperation {
                    to: LeaveTo::QuickStop,
                }
                .into(),
            ),
            (
                "glitch 5000",
                Glitch {
                    um: 5000,
                    cycles: 1,
                }
                .into(),
            ),
            (
                "glitch:-200:3",
                Glitch {
                    um: -200,
                    cycles: 3,
                }
                .into(),
            ),
            ("slow 30", Slow { ms: 30 }.into()),
            ("clear", Injection::Clear),
        ];
        for (s, want) in cases {
            assert_eq!(parse(s), now(want), "{s}");
            // Display gives back a spec that parses to the same.
            assert_eq!(parse(&want.to_string()), now(want), "{want}");
        }
        assert_eq!(parse("burst:5@sync:2000").unwrap().at, Trigger::Sync(2000));
        assert_eq!(
            parse("glitch 5000 @ t:2.5").unwrap().at,
            Trigger::MotionTime(2.5)
        );
        let f = parse("heartbeat:encoder:off@t:1").unwrap();
        assert_eq!(f.to_string(), "heartbeat:encoder:off@t:1");
    }

    #[test]
    fn bad_specs_say_what_to_write() {
        for (s, says) in [
            ("", "write one of"),
            ("explode", "unknown fault `explode`"),
            ("drop:2", "must be in 0..1"),
            ("drop:x", "the drop rate must be a number"),
            ("burst", "missing the number of SYNCs"),
            ("burst:0", "at least 1"),
            ("delay:motor:3", "`drive` or `encoder`"),
            ("heartbeat:drive", "on|off"),
            ("emcy:drive:0x12345", "16 bits"),
            ("corrupt:bits", "`dlc`"),
            ("glitch:1:2:3", "too many words after `glitch`"),
            ("burst:5@sync:0", "counted from 1"),
            ("burst:5@cycle:3", "unknown trigger `cycle`"),
            ("burst:5@t:-1", "must be >= 0 s"),
            (
                "bus-off",
                "a SocketCAN raw socket cannot transmit error frames",
            ),
        ] {
            let e = parse(s).unwrap_err();
            assert!(e.contains(says), "{s}: {e}");
        }
        assert!(
            "burst:5@sync:3"
                .parse::<Injection>()
                .unwrap_err()
                .to_string()
                .contains("not allowed")
        );
    }

    #[test]
    fn triggers_fire_once_in_order() {
        let mut f = Faults::new(1);
        for s in ["burst:1@sync:3", "slow:5@t:0.5", "clear"] {
            f.schedule(s.parse().unwrap());
        }
        assert_eq!(f.due(1, None), vec![Injection::Clear]);
        assert_eq!(f.due(2, None), vec![]);
        assert_eq!(
            f.due(3, None),
            vec![BusFault::DropBurst { cycles: 1 }.into()]
        );
        assert_eq!(f.due(4, Some(0.499)), vec![]);
        assert_eq!(f.due(5, Some(0.5)), vec![BusFault::Slow { ms: 5 }.into()]);
        assert_eq!(f.due(6, Some(1.0)), vec![]);
    }

    fn frame(id: u16, v: u8) -> Frame {
        Frame::new(id, &[v, 0, 0, 0]).unwrap()
    }

    /// Runs `n` SYNCs of the three TPDOs (payload byte 0: the SYNC number).
    fn run(f: &mut Faults, from: u64, n: u64) -> Vec<Vec<Frame>> {
        (from..from + n)
            .map(|k| {
                let mut out = Vec::new();
                let tpdos = [
                    (NodeRole::Drive, frame(0x181, k as u8)),
                    (NodeRole::Drive, frame(0x281, k as u8)),
                    (NodeRole::Encoder, frame(0x182, k as u8)),
                ];
                f.tpdos(k, &tpdos, &mut out);
                out
            })
            .collect()
    }

    #[test]
    fn delay_sends_stale_frames_late_and_flushes_when_it_ends() {
        let mut f = Faults::new(1);
        f.set(BusFault::Delay {
            node: NodeRole::Encoder,
            cycles: 2,
        });
        let out = run(&mut f, 1, 4);
        let ids = |o: &Vec<Frame>| o.iter().map(|f| (f.id(), f.data()[0])).collect::<Vec<_>>();
        assert_eq!(ids(&out[0]), vec![(0x181, 1), (0x281, 1)]);
        assert_eq!(ids(&out[1]), vec![(0x181, 2), (0x281, 2)]);
        assert_eq!(ids(&out[2]), vec![(0x182, 1), (0x181, 3), (0x281, 3)]);
        assert_eq!(ids(&out[3]), vec![(0x182, 2), (0x181, 4), (0x281, 4)]);
        f.set(BusFault::Delay {
            node: NodeRole::Encoder,
            cycles: 0,
        });
        let out = run(&mut f, 5, 1);
        assert_eq!(
            ids(&out[0]),
            vec![(0x182, 3), (0x182, 4), (0x181, 5), (0x281, 5), (0x182, 5)]
        );
        assert_eq!(f.counts.delayed, 4);
    }

    #[test]
    fn drop_rate_is_seeded_and_near_its_rate() {
        let count = |seed| {
            let mut f = Faults::new(seed);
            f.set(BusFault::DropRate { rate: 0.1 });
            let out = run(&mut f, 1, 3000);
            (f.counts.dropped, out)
        };
        let (a, out_a) = count(7);
        let (b, out_b) = count(7);
        assert_eq!((a, &out_a), (b, &out_b), "same seed, same drops");
        assert!((800..1000).contains(&a), "{a} of 9000 at 0.1");
        assert_ne!(count(8).1, out_a, "another seed, other drops");
    }

    #[test]
    fn windows_last_their_cycles_and_clear_ends_everything() {
        let mut f = Faults::new(1);
        f.set(BusFault::Duplicate { cycles: 1 });
        f.set(BusFault::Corrupt {
            kind: Corruption::Dlc,
            cycles: 2,
        });
        f.set(BusFault::Flood {
            frames: 3,
            cycles: 1,
        });
        let out = run(&mut f, 1, 3);
        assert_eq!(out[0].len(), 3 * 2 + 3);
        assert!(out[0][..6].iter().all(|f| f.data().len() == 3));
        assert!(out[0][6..].iter().all(|f| FLOOD_IDS.contains(&f.id())));
        assert_eq!(out[1].len(), 3);
        assert!(
            out[1].iter().all(|f| f.data().len() == 3),
            "corrupt: 2 SYNCs"
        );
        assert!(out[2].iter().all(|f| f.data().len() == 4));
        f.set(BusFault::Slow { ms: 7 });
        f.set(BusFault::DropRate { rate: 1.0 });
        f.clear();
        assert_eq!(run(&mut f, 4, 1)[0].len(), 3);
        assert_eq!(f.slow(), Duration::ZERO);
        assert_eq!(
            (
                f.counts.duplicated,
                f.counts.corrupted,
                f.counts.flood_frames
            ),
            (3, 6, 3)
        );
    }
}
