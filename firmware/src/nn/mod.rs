//! Fixed-point policy inference in the TFLite-Micro "16x8" scheme (as CMSIS-NN implements it):
//! int8 weights (int16 optional) with one scale per output channel, int16 activations with one
//! scale per tensor, int32 accumulators and biases, requantization by a 32-bit multiplier and a
//! shift. Layers: dense, ReLU, ReLU6, residual add, LSTM, softmax / linear / sigmoid heads.
//!
//! The network comes from a policy blob ([`ganglion_protocol::blob`]); all buffers are static.
//!
//! ```text
//! static BANK: PolicyBank (x2 in the node)   bank.load_from(bytes)? / bank.buffer_mut() + load(len)
//! let policy = bank.policy()?;               Workspace::new() once, AgentState::new() per agent
//! policy.run(&mut ws, &mut state[leg], &obs, &mut out)?;   out.argmax / sample(&out, &mut rng)
//! ```
//!
//! Host side (feature `std`): [`FloatNet`] is the float description the trainer exports,
//! [`FloatNet::forward`] the float64 reference, [`quantize`] turns it into blob bytes.

#[cfg(any(test, feature = "std"))]
extern crate std;

pub mod dense;
pub mod engine;
pub mod fixed;
pub mod lstm;
pub mod rng;
pub mod tables;

#[cfg(any(test, feature = "std"))]
pub mod float_ref;
#[cfg(any(test, feature = "std"))]
pub mod quant;

pub use engine::{AgentState, Output, Plan, Policy, PolicyBank, Workspace, MAX_BLOB_LEN};
#[cfg(any(test, feature = "std"))]
pub use float_ref::{FloatNet, FloatNetError, FloatOp, FloatOutput, FloatState};
pub use ganglion_protocol::blob::{pad4, Activation, BlobError, WeightType};
#[cfg(any(test, feature = "std"))]
pub use quant::{quantize, seeded_calibration, QuantOptions, QuantReport};
pub use rng::{sample, Rng};

/// Why a policy could not be loaded or run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NnError {
    /// The blob did not validate.
    Blob(BlobError),
    /// The blob does not fit in a bank.
    BlobTooLarge {
        /// Its length.
        len: usize,
        /// The bank's capacity.
        capacity: usize,
    },
    /// The observation has the wrong width.
    InputLength {
        /// Width the network takes.
        expected: usize,
        /// Width given.
        got: usize,
    },
    /// The bytes given are not the blob the plan was made from.
    PlanMismatch,
    /// A plan inconsistent with its own limits (cannot happen for a plan made by `Plan::new`).
    Internal,
}

impl core::fmt::Display for NnError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            NnError::Blob(e) => write!(f, "{e}"),
            NnError::BlobTooLarge { len, capacity } => write!(
                f,
                "policy blob of {len} bytes exceeds the bank ({capacity})"
            ),
            NnError::InputLength { expected, got } => write!(
                f,
                "observation has {got} values, the policy takes {expected}"
            ),
            NnError::PlanMismatch => write!(f, "plan does not belong to these blob bytes"),
            NnError::Internal => write!(f, "inconsistent plan"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for NnError {}

impl From<BlobError> for NnError {
    fn from(e: BlobError) -> Self {
        NnError::Blob(e)
    }
}
