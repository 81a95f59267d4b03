//! `sea-synth`: control numerics, the cable-driven series elastic actuator (SEA) model of
//! Yu, Zou & Sun (MSSP 2019), its frequency-band requirements, and the analysis of
//! stiffness controllers `u = K1 y + K2 e` against them.
//!
//! Cargo features, all on by default: `plot` (the `plot` module, SVG figures),
//! `tune` (the `tune` synthesis and the `sweep` over stiffnesses) and `cli` (the
//! `sea-synth` binary; implies the other two). Without them the crate is the numerics,
//! the model, the requirements and the analysis, which is what the driver and the
//! simulator use.
#![deny(missing_docs)]

pub mod analysis;
pub mod baseline;
pub mod closed_loop;
pub mod controller;
#[cfg(feature = "tune")]
pub mod front;
pub mod lti;
pub mod norms;
pub mod plant;
#[cfg(feature = "plot")]
pub mod plot;
pub mod recording;
pub mod report;
pub mod requirements;
pub mod rng;
pub mod robust;
pub mod sampled;
pub mod simulate;
#[cfg(feature = "tune")]
pub mod sweep;
pub mod toml_file;
#[cfg(feature = "tune")]
pub mod tune;
