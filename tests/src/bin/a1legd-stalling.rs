//! `a1legd-stalling`: the daemon for the last-gasp tests. It is `a1legd` (the same command
//! line and run) with the RT loop's clock wrapped to stall or panic after the ticks
//! `A1LEGD_STALL_AFTER_TICKS` / `A1LEGD_PANIC_AFTER_TICKS` ask for ([`hil_tests::stall`]).
//! A test binary: it is never installed, and the shipped `a1legd` carries none of this.

use hil_tests::stall::{Stall, StallClock};
use std::process::ExitCode;

fn main() -> ExitCode {
    let stall = match Stall::from_env() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if let Some(s) = stall {
        eprintln!("a1legd-stalling: stall injection armed: {s:?}");
    }
    a1legd::cli::main(Some(Box::new(move |clock| {
        Box::new(StallClock::new(clock, stall))
    })))
}
