//! Every run config shipped in `configs/` parses and validates, so that a command the README
//! or a config's own comment names does not fail on its first line.

use std::path::Path;

use iob_config::RunConfig;

#[test]
fn every_shipped_run_config_validates() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
    let mut checked = Vec::new();
    for entry in std::fs::read_dir(&dir).expect("configs/ is there") {
        let path = entry.unwrap().path();
        // Suites live in configs/experiments and configs/continual, and have their own tests.
        if path.extension().is_some_and(|e| e == "toml") {
            RunConfig::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            checked.push(path.file_name().unwrap().to_string_lossy().into_owned());
        }
    }
    for name in ["quickstart.toml", "paper.toml", "bench-e2e-hammer.toml"] {
        assert!(
            checked.iter().any(|c| c == name),
            "{name} was not checked: {checked:?}"
        );
    }
}
