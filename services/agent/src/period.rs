//! The update period of the paper's eq. (5): `runs::agent::UpdatePeriod`
//! (the `[agent.period]` table), re-exported.

pub use runs::agent::{PeriodMode, UpdatePeriod};
