//! The loop crate runs on the robot PC's real-time thread: it depends on nothing the robot
//! does not run (no emulator, no simulator's file formats or random numbers). The in-process
//! plant link lives with the emulator (leg-plant's `loop-link` feature).

#[test]
fn the_loop_crate_depends_on_no_emulator() {
    let manifest = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml"))
        .expect("leg-loop's Cargo.toml");
    let manifest: toml::Table = toml::from_str(&manifest).expect("a TOML manifest");
    let deps = manifest["dependencies"]
        .as_table()
        .expect("a [dependencies] table");
    for banned in ["leg-plant", "mock-motor", "toml", "rand", "rand_chacha"] {
        assert!(
            !deps.contains_key(banned),
            "leg-loop depends on {banned}: {:?}",
            deps.keys().collect::<Vec<_>>()
        );
    }
    // The tests may run the emulated leg: it is a dev-dependency only.
    assert!(
        manifest["dev-dependencies"]
            .as_table()
            .is_some_and(|d| d.contains_key("leg-plant"))
    );
}
