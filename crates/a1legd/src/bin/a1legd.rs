//! `a1legd`: the real-time daemon for the A1's legs.

fn main() -> std::process::ExitCode {
    a1legd::cli::main(None)
}
