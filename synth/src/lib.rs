//! `sea-synth`: control numerics, the cable-driven series elastic actuator (SEA) model of
//! Yu, Zou & Sun (MSSP 2019), its frequency-band requirements, and the analysis of
//! stiffness controllers `u = K1 y + K2 e` against them.
#![deny(missing_docs)]

pub mod analysis;
pub mod closed_loop;
pub mod controller;
pub mod lti;
pub mod norms;
pub mod plant;
pub mod plot;
pub mod report;
pub mod requirements;
pub mod sampled;
pub mod simulate;
pub mod sweep;
pub mod toml_file;
pub mod tune;
