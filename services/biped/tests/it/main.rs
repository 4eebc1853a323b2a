//! `biped`'s command tests, one binary: argument refusals, `simulate`,
//! `eval`, `experiments`, `optimum` and `render` as a user runs them (the binary), with
//! the helpers in `util`.

mod args;
mod commands;
mod eval;
mod experiments;
mod optimum;
mod simulate;
mod util;
