//! `biped-worker`: one worker as its own binary.

fn main() -> std::process::ExitCode {
    process::exit(worker::cli::main_from_args(std::env::args_os()))
}
