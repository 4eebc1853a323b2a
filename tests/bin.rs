//! `biped` as the end-to-end suite runs it: the same `biped::main`, built
//! by cargo for this crate's tests (`CARGO_BIN_EXE_biped-e2e`), so that
//! `cargo test -p e2e` never runs a stale `target/…/biped`.

fn main() -> std::process::ExitCode {
    biped::main()
}
