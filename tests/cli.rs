//! The `iob` binary's basic contract: version, help, clean errors.

use std::process::Command;

fn iob() -> Command {
    Command::new(env!("CARGO_BIN_EXE_iob"))
}

#[test]
fn version_and_help_work() {
    let out = iob().arg("--version").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.starts_with("iob ") && text.contains(env!("CARGO_PKG_VERSION")),
        "{text}"
    );

    let out = iob().arg("--help").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("Usage: iob"), "{text}");
}

#[test]
fn launcher_without_its_program_says_how_to_build_it() {
    let dir = tempfile::tempdir().unwrap();
    let lonely = dir.path().join("iob");
    std::fs::copy(env!("CARGO_BIN_EXE_iob"), &lonely).unwrap();
    let out = Command::new(&lonely).arg("--version").output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("iob-core is missing") && err.contains("make build"),
        "{err}"
    );
}

#[test]
fn unknown_subcommand_is_a_usage_error_not_a_panic() {
    let out = iob().arg("frobnicate").output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("unrecognized subcommand") && !err.contains("panicked"),
        "{err}"
    );
}

/// `iob ... | head`: a reader that goes away ends the program quietly (SIGPIPE), never
/// with a panic message.
#[test]
fn a_closed_stdout_pipe_ends_the_program_without_a_panic() {
    use std::os::unix::process::ExitStatusExt;
    use std::process::Stdio;
    let mut child = iob()
        .args(["env", "list"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take()); // the reader is gone before the program writes
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("internal error"), "{err}");
    const SIGPIPE: i32 = 13; // on Linux
    assert_eq!(out.status.signal(), Some(SIGPIPE), "{:?}", out.status);
}
