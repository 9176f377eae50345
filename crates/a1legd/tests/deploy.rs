//! The deployment files: the systemd unit passes `systemd-analyze verify`, and
//! `deploy/install.sh` installs the expected tree into a throwaway DESTDIR, changes nothing
//! on a second run, never overwrites an edited configuration, and writes nothing with
//! `--dry-run`.

use std::collections::BTreeMap;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::SystemTime;

mod common;
use common::repo_root;

fn text(out: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn systemd_analyze() -> PathBuf {
    for dir in ["/usr/bin", "/bin", "/usr/local/bin"] {
        let p = Path::new(dir).join("systemd-analyze");
        if p.exists() {
            return p;
        }
    }
    panic!("systemd-analyze not found: install Debian's systemd package (scripts/setup-host does)");
}

fn write_executable(path: &Path, body: &str) {
    std::fs::write(path, body).unwrap();
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755)).unwrap();
}

/// Runs `systemd-analyze verify` on the unit with ExecStart pointing at `exec_start`;
/// returns the diagnostics that concern the unit.
fn verify_unit(unit_text: &str, exec_start: &Path) -> (bool, Vec<String>, String) {
    let dir = tempfile::tempdir().unwrap();
    let unit = dir.path().join("a1legd.service");
    let text_with_binary =
        unit_text.replace("/usr/local/bin/a1legd", &exec_start.to_string_lossy());
    std::fs::write(&unit, text_with_binary).unwrap();
    let out = Command::new(systemd_analyze())
        .arg("verify")
        .arg(&unit)
        .env("SYSTEMD_LOG_COLOR", "0")
        .output()
        .unwrap();
    let all = text(&out);
    let about_unit: Vec<String> = String::from_utf8_lossy(&out.stderr)
        .lines()
        .chain(String::from_utf8_lossy(&out.stdout).lines())
        .filter(|l| l.contains("a1legd"))
        .map(str::to_string)
        .collect();
    (out.status.success(), about_unit, all)
}

#[test]
fn unit_passes_systemd_analyze_verify() {
    let unit_text = std::fs::read_to_string(repo_root().join("deploy/a1legd.service")).unwrap();
    let bin = tempfile::tempdir().unwrap();
    let daemon = bin.path().join("a1legd");
    write_executable(&daemon, "#!/bin/sh\nexit 0\n");
    let (ok, diagnostics, all) = verify_unit(&unit_text, &daemon);
    assert!(ok, "systemd-analyze verify failed:\n{all}");
    assert!(
        diagnostics.is_empty(),
        "systemd-analyze verify complained about the unit:\n{}",
        diagnostics.join("\n")
    );
}

#[test]
fn verify_catches_a_broken_unit() {
    // The check above would be worthless if verify accepted anything: a misspelt key and a
    // bad service type must show up as diagnostics.
    let unit_text = std::fs::read_to_string(repo_root().join("deploy/a1legd.service"))
        .unwrap()
        .replace("Type=notify", "Type=notifyy")
        .replace("WatchdogSec=", "WatchDogSec=");
    let bin = tempfile::tempdir().unwrap();
    let daemon = bin.path().join("a1legd");
    write_executable(&daemon, "#!/bin/sh\nexit 0\n");
    let (_, diagnostics, all) = verify_unit(&unit_text, &daemon);
    assert!(
        diagnostics.iter().any(|l| l.contains("notifyy")),
        "no diagnostic for the bad type:\n{all}"
    );
    assert!(
        diagnostics.iter().any(|l| l.contains("WatchDogSec")),
        "no diagnostic for the unknown key:\n{all}"
    );
}

#[test]
fn unit_has_the_required_settings() {
    let unit = std::fs::read_to_string(repo_root().join("deploy/a1legd.service")).unwrap();
    let settings: BTreeMap<&str, &str> = unit
        .lines()
        .map(str::trim)
        .filter(|l| !l.starts_with('#') && !l.starts_with('['))
        .filter_map(|l| l.split_once('='))
        .collect();
    let want = [
        ("Type", "notify"),
        ("Restart", "on-failure"),
        ("ExecReload", "/bin/kill -HUP $MAINPID"),
        ("User", "a1legd"),
        ("AmbientCapabilities", "CAP_SYS_NICE CAP_IPC_LOCK"),
        ("LimitMEMLOCK", "infinity"),
        ("ProtectSystem", "strict"),
        ("ProtectHome", "yes"),
        ("PrivateTmp", "yes"),
        ("NoNewPrivileges", "yes"),
        ("ReadWritePaths", "/var/lib/a1legd/recordings"),
        ("RuntimeDirectory", "a1legd"),
        ("ConfigurationDirectory", "a1legd"),
        (
            "ExecStart",
            "/usr/local/bin/a1legd --config /etc/a1legd/a1legd.toml",
        ),
    ];
    for (key, value) in want {
        assert_eq!(settings.get(key).copied(), Some(value), "{key}");
    }
    assert!(settings.contains_key("WatchdogSec"));
    assert!(settings.contains_key("LimitRTPRIO"));
}

#[test]
fn unit_paths_agree_with_the_robot_config() {
    let robot = std::fs::read_to_string(repo_root().join("config/robot.toml")).unwrap();
    let robot: toml::Value = toml::from_str(&robot).unwrap();
    assert_eq!(
        robot["status"]["socket"].as_str(),
        Some("/run/a1legd/status.sock"),
        "the socket must live in the unit's RuntimeDirectory"
    );
    assert_eq!(
        robot["recording"]["dir"].as_str(),
        Some("/var/lib/a1legd/recordings"),
        "recordings must go to the unit's only ReadWritePaths"
    );
    assert_eq!(
        a1legd_api::status::DEFAULT_SOCKET,
        "/run/a1legd/status.sock"
    );
}

/// Fake binaries (the installer copies whatever is there).
fn fake_bin_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for name in ["a1legd", "a1leg", "mock-motor"] {
        write_executable(
            &dir.path().join(name),
            &format!("#!/bin/sh\necho fake {name}\n"),
        );
    }
    dir
}

fn install(destdir: &Path, bins: &Path, extra: &[&str]) -> Output {
    let out = Command::new("bash")
        .arg(repo_root().join("deploy/install.sh"))
        .arg("--bin-dir")
        .arg(bins)
        .args(extra)
        .env("DESTDIR", destdir)
        .output()
        .unwrap();
    assert!(out.status.success(), "install.sh failed:\n{}", text(&out));
    out
}

/// Every file and directory below `root` with its content (files), mode and mtime.
fn snapshot(root: &Path) -> BTreeMap<PathBuf, (Option<Vec<u8>>, u32, SystemTime)> {
    fn walk(
        root: &Path,
        dir: &Path,
        out: &mut BTreeMap<PathBuf, (Option<Vec<u8>>, u32, SystemTime)>,
    ) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            let meta = std::fs::symlink_metadata(&path).unwrap();
            let rel = path.strip_prefix(root).unwrap().to_path_buf();
            let mode = meta.permissions().mode() & 0o7777;
            let mtime = meta.modified().unwrap();
            if meta.is_dir() {
                out.insert(rel, (None, mode, mtime));
                walk(root, &path, out);
            } else {
                out.insert(rel, (Some(std::fs::read(&path).unwrap()), mode, mtime));
            }
        }
    }
    let mut out = BTreeMap::new();
    if root.exists() {
        walk(root, root, &mut out);
    }
    out
}

fn mode_of(path: &Path) -> u32 {
    std::fs::metadata(path).unwrap().permissions().mode() & 0o777
}

#[test]
fn install_into_destdir_lays_out_the_tree() {
    let bins = fake_bin_dir();
    let stage = tempfile::tempdir().unwrap();
    let root = stage.path();
    install(root, bins.path(), &[]);
    let repo = repo_root();

    for name in ["a1legd", "a1leg", "mock-motor"] {
        let p = root.join("usr/local/bin").join(name);
        assert_eq!(
            std::fs::read_to_string(&p).unwrap(),
            format!("#!/bin/sh\necho fake {name}\n")
        );
        assert_eq!(mode_of(&p), 0o755, "{}", p.display());
    }
    let config = root.join("etc/a1legd/a1legd.toml");
    assert_eq!(
        std::fs::read(&config).unwrap(),
        std::fs::read(repo.join("config/robot.toml")).unwrap()
    );
    assert_eq!(mode_of(&config), 0o644);
    let unit = std::fs::read_to_string(root.join("etc/systemd/system/a1legd.service")).unwrap();
    assert!(unit.contains("ExecStart=/usr/local/bin/a1legd --config /etc/a1legd/a1legd.toml"));
    assert!(
        !unit.contains(&*root.to_string_lossy()),
        "DESTDIR leaked into the unit"
    );
    assert!(root.join("var/lib/a1legd/recordings").is_dir());
    assert!(
        root.join("usr/local/share/a1legd/assets/truth/a1-2022.toml")
            .is_file()
    );
    assert!(
        root.join("usr/local/share/a1legd/config/default.toml")
            .is_file()
    );
    assert!(
        root.join("usr/local/share/doc/a1legd/operator-guide.md")
            .is_file()
    );
    assert!(
        root.join("usr/local/share/doc/a1legd/host-setup.md")
            .is_file()
    );
    // Every asset of the repository is installed.
    let assets_in_repo = snapshot(&repo.join("assets"));
    let assets_installed = snapshot(&root.join("usr/local/share/a1legd/assets"));
    for (rel, (content, _, _)) in &assets_in_repo {
        if content.is_some() {
            assert_eq!(
                assets_installed.get(rel).map(|e| &e.0),
                Some(content),
                "asset {}",
                rel.display()
            );
        }
    }
}

#[test]
fn second_install_changes_nothing() {
    let bins = fake_bin_dir();
    let stage = tempfile::tempdir().unwrap();
    install(stage.path(), bins.path(), &[]);
    let before = snapshot(stage.path());
    // mtimes need a visible step to prove nothing was rewritten.
    std::thread::sleep(std::time::Duration::from_millis(20));
    let out = install(stage.path(), bins.path(), &[]);
    let after = snapshot(stage.path());
    assert_eq!(before.len(), after.len());
    for (path, entry) in &before {
        assert_eq!(after.get(path), Some(entry), "{} changed", path.display());
    }
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("nothing to do"),
        "{}",
        text(&out)
    );
}

#[test]
fn an_edited_config_is_never_overwritten() {
    let bins = fake_bin_dir();
    let stage = tempfile::tempdir().unwrap();
    install(stage.path(), bins.path(), &[]);
    let config = stage.path().join("etc/a1legd/a1legd.toml");
    let edited = "# edited by the lab\n[controller]\nmode = \"hold\"\n";
    std::fs::write(&config, edited).unwrap();
    // A new build of a1leg: the binary is updated, the config is kept.
    write_executable(&bins.path().join("a1leg"), "#!/bin/sh\necho new a1leg\n");
    let out = install(stage.path(), bins.path(), &[]);
    assert_eq!(std::fs::read_to_string(&config).unwrap(), edited);
    assert_eq!(
        std::fs::read(stage.path().join("etc/a1legd/a1legd.toml.new")).unwrap(),
        std::fs::read(repo_root().join("config/robot.toml")).unwrap()
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("keeping"));
    assert_eq!(
        std::fs::read_to_string(stage.path().join("usr/local/bin/a1leg")).unwrap(),
        "#!/bin/sh\necho new a1leg\n"
    );
    // And the run after that is quiet again.
    let before = snapshot(stage.path());
    let out = install(stage.path(), bins.path(), &[]);
    assert_eq!(snapshot(stage.path()), before);
    assert!(String::from_utf8_lossy(&out.stdout).contains("nothing to do"));
}

#[test]
fn dry_run_writes_nothing() {
    let bins = fake_bin_dir();
    let stage = tempfile::tempdir().unwrap();
    let out = install(stage.path(), bins.path(), &["--dry-run"]);
    assert!(snapshot(stage.path()).is_empty(), "dry run wrote files");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("would install"), "{stdout}");
    assert!(stdout.contains("a1legd.service"), "{stdout}");

    // On an installed tree with an outdated binary: reports the change, makes none.
    install(stage.path(), bins.path(), &[]);
    write_executable(&bins.path().join("a1legd"), "#!/bin/sh\necho newer\n");
    let before = snapshot(stage.path());
    let out = install(stage.path(), bins.path(), &["--dry-run"]);
    assert_eq!(snapshot(stage.path()), before);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("would install"), "{stdout}");
    assert!(stdout.contains("usr/local/bin/a1legd"), "{stdout}");
}

#[test]
fn prefix_moves_binaries_and_the_units_exec_start() {
    let bins = fake_bin_dir();
    let stage = tempfile::tempdir().unwrap();
    install(stage.path(), bins.path(), &["--prefix", "/opt/a1leg"]);
    assert!(stage.path().join("opt/a1leg/bin/a1legd").is_file());
    let unit =
        std::fs::read_to_string(stage.path().join("etc/systemd/system/a1legd.service")).unwrap();
    assert!(
        unit.contains("ExecStart=/opt/a1leg/bin/a1legd --config"),
        "{unit}"
    );
    assert!(!unit.contains("/usr/local"), "{unit}");
    // The installed unit still verifies (binary path substituted into the staged tree).
    let (ok, diagnostics, all) = verify_unit(
        &unit.replace("/opt/a1leg/bin/a1legd", "/usr/local/bin/a1legd"),
        &stage.path().join("opt/a1leg/bin/a1legd"),
    );
    assert!(ok && diagnostics.is_empty(), "{all}");
}

#[test]
fn bad_arguments_and_missing_binaries_are_refused_clearly() {
    let stage = tempfile::tempdir().unwrap();
    let empty = tempfile::tempdir().unwrap();
    let out = Command::new("bash")
        .arg(repo_root().join("deploy/install.sh"))
        .arg("--bin-dir")
        .arg(empty.path())
        .env("DESTDIR", stage.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("a1legd") && stderr.contains("not found"),
        "{stderr}"
    );
    assert!(snapshot(stage.path()).is_empty());

    // A binary that reads the tests' stall-injection variables is never installed as a1legd.
    let test_build = fake_bin_dir();
    write_executable(
        &test_build.path().join("a1legd"),
        "#!/bin/sh\n# reads A1LEGD_STALL_AFTER_TICKS\n",
    );
    let out = Command::new("bash")
        .arg(repo_root().join("deploy/install.sh"))
        .arg("--bin-dir")
        .arg(test_build.path())
        .env("DESTDIR", stage.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("stall-injection"), "{stderr}");
    assert!(snapshot(stage.path()).is_empty());

    let out = Command::new("bash")
        .arg(repo_root().join("deploy/install.sh"))
        .arg("--frobnicate")
        .env("DESTDIR", stage.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--frobnicate"));

    let out = Command::new("bash")
        .arg(repo_root().join("deploy/install.sh"))
        .args(["--prefix", "relative/dir"])
        .env("DESTDIR", stage.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("absolute"));
}
