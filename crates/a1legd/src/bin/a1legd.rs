//! `a1legd`: the real-time daemon for one A1 leg.

fn main() {
    eprintln!("a1legd: not yet available in this build");
    std::process::exit(2);
}
