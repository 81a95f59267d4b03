//! `sea-synth`: control numerics, the cable-driven series elastic actuator (SEA) model of
//! Yu, Zou & Sun (MSSP 2019), its frequency-band requirements, and the analysis of
//! stiffness controllers `u = K1 y + K2 e` against them.
#![deny(missing_docs)]

pub mod lti;
pub mod norms;
