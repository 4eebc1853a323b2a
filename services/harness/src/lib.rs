//! The measuring harnesses of `biped`: `bench` (`biped bench-server`),
//! `bench_train` (`biped bench-train`), the churn harness (`soak`) and its
//! flooder (`flood`), each a `run(args)` over its clap arguments; `args`
//! holds the value parsers the commands share.

pub mod args;
pub mod bench;
pub mod bench_train;
pub mod flood;
pub mod soak;
