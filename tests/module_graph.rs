//! No import circle between the modules of a crate (`tests/modgraph.py` reads the `use
//! crate::…`, `crate::x` and `super::` paths of every module, test modules included).

use std::path::Path;
use std::process::Command;

/// The crates under `crates/` that have modules, by folder name: all but `proto` (one file of
/// generated code) and `cli` (the binary's sources, not a crate with a `lib.rs`).
const CRATES: &[&str] = &[
    "agent",
    "config",
    "env",
    "metaworld",
    "report",
    "runtime",
    "transport",
];

#[test]
fn no_crate_has_an_import_circle() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for krate in CRATES {
        let src = root.join("crates").join(krate).join("src");
        assert!(src.is_dir(), "{} is not a folder", src.display());
        let out = Command::new("python3")
            .arg(root.join("tests/modgraph.py"))
            .arg(&src)
            .output()
            .expect("python3 runs tests/modgraph.py");
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && stdout.contains("no cycles"),
            "crate {krate} has an import circle:\n{stdout}{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
