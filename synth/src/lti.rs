//! Linear time-invariant systems: representations and the algorithms that act on them.
//!
//! Representations ([`StateSpace`], [`TransferFunction`], [`ImproperStateSpace`]) are kept
//! apart from the algorithms (interconnection, frequency response, discretization), in the
//! manner of python-control and ControlSystems.jl.

mod discretize;
pub mod eigen;
mod freqresp;
mod improper;
mod interconnect;
pub mod root_radius;
mod state_space;
mod transfer_function;

pub use discretize::{Discretization, DiscretizeError, EXP_NORM_MAX, FohStepper};
pub use eigen::EigenError;
pub use freqresp::FrequencyResponse;
pub use improper::ImproperStateSpace;
pub use interconnect::InterconnectError;
pub use state_space::{Domain, StateSpace, StateSpaceError};
pub use transfer_function::{TransferFunction, TransferFunctionError, poly_mul};
// The synthesis' screening of the family's loops (`tune` feature) is their only user.
#[cfg(feature = "tune")]
pub(crate) use transfer_function::{poly_add, polyval};
