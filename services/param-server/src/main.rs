//! `biped-param-server`: the parameter server as its own binary.

fn main() -> std::process::ExitCode {
    process::exit(param_server::cli::main_from_args(std::env::args_os()))
}
