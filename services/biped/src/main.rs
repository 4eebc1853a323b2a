//! `biped`: the command line of biped-a3c (see the `biped` library).

fn main() -> std::process::ExitCode {
    biped::main()
}
