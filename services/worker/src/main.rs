//! `biped-worker`: one A3C worker as its own binary.

fn main() -> anyhow::Result<()> {
    worker::cli::main_from_args(std::env::args_os())
}
