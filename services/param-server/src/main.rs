//! `biped-param-server`: the parameter server as its own binary.

fn main() -> anyhow::Result<()> {
    param_server::cli::main_from_args(std::env::args_os())
}
