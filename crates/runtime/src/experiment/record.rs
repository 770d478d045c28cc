//! A run's provenance, `experiment.json`: which grid cell it is, what code ran it, and when.

use std::fs;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::plan::PlannedRun;
use super::suite::Suite;

/// Provenance of one run of a grid, `<run_dir>/experiment.json` (read by `iob report`).
pub const EXPERIMENT_FILE: &str = "experiment.json";

/// The commit this binary was built from (see `build.rs`), if it was built in a checkout.
pub const BUILD_COMMIT: Option<&str> = option_env!("IOB_BUILD_COMMIT");

/// `<run_dir>/experiment.json`: which grid cell a run folder is, and what code ran it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExperimentRecord {
    pub suite: String,
    pub method: String,
    pub target: String,
    pub seed: u64,
    /// Written inline (`commit`, `dirty`, `build_commit`, ...), as before it was shared.
    #[serde(flatten)]
    pub provenance: Provenance,
}

/// What code ran a run and when: the part of a run's record that grids and continual
/// suites share.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// `git rev-parse HEAD` in the directory the run was started from (null outside a
    /// checkout).
    pub commit: Option<String>,
    /// Whether that checkout had uncommitted changes (null outside a checkout).
    pub dirty: Option<bool>,
    /// The commit the running binary was built from (HEAD when it was built; null for a
    /// build outside a checkout, and in records written before it was kept). It differs
    /// from `commit` when a binary built elsewhere or earlier ran.
    #[serde(default)]
    pub build_commit: Option<String>,
    pub iob_version: String,
    /// First start, RFC 3339 UTC.
    pub started_at: String,
    /// Every later resume, RFC 3339 UTC.
    #[serde(default)]
    pub resumed_at: Vec<String>,
}

/// The git checkout a grid or continual suite was started from ([`Checkout::current`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Checkout {
    /// `git rev-parse HEAD`; `None` outside a checkout.
    pub commit: Option<String>,
    /// Whether it had uncommitted changes; `None` outside a checkout.
    pub dirty: Option<bool>,
}

impl Checkout {
    /// The commit and dirtiness of the git checkout in the current directory, if it is one.
    pub fn current() -> Self {
        let git = |args: &[&str]| {
            Command::new("git")
                .args(args)
                .stderr(Stdio::null())
                .output()
                .ok()
                .filter(|o| o.status.success())
                .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
        };
        let commit = git(&["rev-parse", "HEAD"]);
        let dirty = commit
            .as_ref()
            .and_then(|_| git(&["status", "--porcelain"]))
            .map(|s| !s.is_empty());
        Self { commit, dirty }
    }

    /// Says on stderr when this binary was built from another commit than the checkout's
    /// HEAD: legitimate (a binary kept aside while the checkout moves on), but `commit` must
    /// not pass for the code that ran, so the records (named by `records`) keep both.
    pub fn warn_if_built_elsewhere(&self, records: &str) {
        if let (Some(checkout), Some(built)) = (&self.commit, BUILD_COMMIT)
            && checkout != built
        {
            eprintln!(
                "warning: this binary was built from commit {built}, the checkout is at \
                 {checkout}; each run's {records} records both (`build_commit`, `commit`)"
            );
        }
    }
}

impl Provenance {
    /// A record of a first start now, from the checkout and this binary's build.
    pub fn started(checkout: &Checkout) -> Self {
        Self {
            commit: checkout.commit.clone(),
            dirty: checkout.dirty,
            build_commit: BUILD_COMMIT.map(str::to_owned),
            iob_version: env!("CARGO_PKG_VERSION").to_owned(),
            started_at: rfc3339_utc(SystemTime::now()),
            resumed_at: Vec::new(),
        }
    }
}

/// A run folder's record that carries a [`Provenance`]: a grid's `experiment.json`, a
/// continual suite's `provenance.json`.
pub trait RunRecord: DeserializeOwned {
    fn provenance_mut(&mut self) -> &mut Provenance;
}

impl RunRecord for ExperimentRecord {
    fn provenance_mut(&mut self) -> &mut Provenance {
        &mut self.provenance
    }
}

/// The record of a run being resumed now: the one stored at `path` (or `fresh`, for a
/// folder from before records were kept, which starts its record at this resume), with
/// this resume's time added.
pub fn resumed_record<R: RunRecord>(path: &Path, fresh: impl FnOnce() -> R) -> R {
    let mut record = fs::read_to_string(path)
        .ok()
        .and_then(|t| serde_json::from_str::<R>(&t).ok())
        .unwrap_or_else(fresh);
    record
        .provenance_mut()
        .resumed_at
        .push(rfc3339_utc(SystemTime::now()));
    record
}

pub(super) fn new_record(suite: &Suite, run: &PlannedRun, checkout: &Checkout) -> ExperimentRecord {
    ExperimentRecord {
        suite: suite.name.clone(),
        method: run.method.clone(),
        target: run.target.clone(),
        seed: run.seed,
        provenance: Provenance::started(checkout),
    }
}

/// `time` as RFC 3339 in UTC, to the second (e.g. `2026-12-15T20:23:00Z`).
pub fn rfc3339_utc(time: SystemTime) -> String {
    let secs = time.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Days since 1970-01-01 to a civil date (H. Hinnant's `civil_from_days`).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    #[test]
    fn rfc3339_of_known_instants() {
        let at = |s: u64| rfc3339_utc(UNIX_EPOCH + Duration::from_secs(s));
        assert_eq!(at(0), "1970-01-01T00:00:00Z");
        assert_eq!(at(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(at(1_798_761_599), "2026-12-31T23:59:59Z");
    }

    fn record(seed: u64) -> ExperimentRecord {
        let checkout = Checkout {
            commit: Some("abc".into()),
            dirty: Some(false),
        };
        ExperimentRecord {
            suite: "s".into(),
            method: "sac".into(),
            target: "reach-v3".into(),
            seed,
            provenance: Provenance::started(&checkout),
        }
    }

    #[test]
    fn a_resume_keeps_the_stored_record_and_adds_its_time() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(EXPERIMENT_FILE);
        let mut stored = record(1);
        stored.provenance.started_at = "2026-01-01T00:00:00Z".into();
        stored.provenance.resumed_at = vec!["2026-01-02T00:00:00Z".into()];
        fs::write(&path, serde_json::to_vec(&stored).unwrap()).unwrap();

        let resumed = resumed_record(&path, || record(2));
        assert_eq!(resumed.seed, 1, "the stored record, not the fresh one");
        assert_eq!(resumed.provenance.started_at, "2026-01-01T00:00:00Z");
        assert_eq!(resumed.provenance.resumed_at.len(), 2);
        assert_eq!(resumed.provenance.resumed_at[0], "2026-01-02T00:00:00Z");

        // A folder with no (or an unreadable) record starts its record at this resume.
        fs::write(&path, b"not json").unwrap();
        let fresh = resumed_record(&path, || record(2));
        assert_eq!(fresh.seed, 2);
        assert_eq!(fresh.provenance.resumed_at.len(), 1);
    }
}
