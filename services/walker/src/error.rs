use thiserror::Error;

/// Everything the simulator can refuse.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum WalkerError {
    /// A configuration field is out of its domain.
    #[error("walker config: `{field}` {reason}")]
    Config {
        /// The field's name as in the TOML.
        field: &'static str,
        /// What it must be.
        reason: String,
    },
    /// An action component is non-finite or outside its range.
    #[error("action `{name}` = {value} is outside its range [{lo}, {hi}]")]
    ActionOutOfRange {
        /// `vp`, `vk` or `sa`.
        name: &'static str,
        /// The value given.
        value: f64,
        /// Lower end of the range.
        lo: f64,
        /// Upper end of the range.
        hi: f64,
    },
    /// A reset or state value is not usable.
    #[error("invalid state: {0}")]
    State(String),
    /// The episode has ended in a fall; call `reset` first.
    #[error("the walker has fallen; call reset before stepping again")]
    Fallen,
    /// The integrator could not continue (non-finite state).
    #[error("the integrator failed at t = {t} s: state is not finite")]
    Integration {
        /// Time into the step.
        t: f64,
    },
}
