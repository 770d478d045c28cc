//! Embeds the commit this crate was built from (`IOB_BUILD_COMMIT`), so that a run's
//! provenance names the code that ran it, not only the checkout it was started from.

use std::path::PathBuf;
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_owned())
}

fn main() {
    println!("cargo:rerun-if-env-changed=IOB_BUILD_COMMIT");
    if let Ok(commit) = std::env::var("IOB_BUILD_COMMIT") {
        // Set by a packager that builds outside a checkout.
        println!("cargo:rustc-env=IOB_BUILD_COMMIT={commit}");
        return;
    }
    let Some(git_dir) = git(&["rev-parse", "--absolute-git-dir"]).map(PathBuf::from) else {
        return; // not built from a checkout: the record says null
    };
    // In a linked worktree HEAD is the worktree's own, the branches the repository's.
    let common_dir = git(&["rev-parse", "--path-format=absolute", "--git-common-dir"])
        .map_or_else(|| git_dir.clone(), PathBuf::from);
    // A new commit moves HEAD or the branch it points to (loose or packed).
    // (A path that does not exist would make Cargo rerun this script on every build.)
    let watched = [
        git_dir.join("HEAD"),
        common_dir.join("refs/heads"),
        common_dir.join("packed-refs"),
    ];
    for path in watched.iter().filter(|p| p.exists()) {
        println!("cargo:rerun-if-changed={}", path.display());
    }
    if let Some(commit) = git(&["rev-parse", "HEAD"]) {
        println!("cargo:rustc-env=IOB_BUILD_COMMIT={commit}");
    }
}
