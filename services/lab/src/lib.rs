//! The science of biped-a3c, as a library that `biped` dispatches to and
//! tests call directly: evaluating a model ([`eval`]), in-process learning
//! into a run directory ([`learn`]), the paper's statistics of a run
//! ([`report`]), the paper's experiment suites ([`experiments`]), an
//! animated SVG of a gait ([`render`]), plots ([`plot`]), the simulator
//! under a constant action ([`simulate`]) and the statistics they share
//! ([`stats`]).
//!
//! Files it reads and writes inside run directories go through
//! `runs::RunDir`; plots and series beside them are its own.

pub mod eval;
pub mod experiments;
pub mod learn;
pub mod optimum;
pub mod plot;
pub mod render;
pub mod report;
pub mod simulate;
pub mod stats;
