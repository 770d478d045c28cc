//! Where a continual suite stands (`iob continual status`, and what `iob continual run
//! --dry-run` prints): each chain's first unfinished task, each reference's state, read
//! from the run folders without starting anything.

use std::path::Path;

use anyhow::Result;
use iob_config::RunConfig;

use super::{ContinualSuite, SEQUENCE_EVAL_FILE};
use crate::experiment::{RunState, aligned_table, config_difference, run_state};

/// How far the suite's chains and references are.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SuiteProgress {
    /// Chains whose every task is trained and evaluated.
    pub complete_chains: usize,
    pub chains: usize,
    pub done_references: usize,
    pub references: usize,
    /// The table: method, seed, state, folder.
    pub table: String,
    /// Folders that hold a config other than the one the suite resolves now.
    pub notes: Vec<String>,
}

impl SuiteProgress {
    /// The heading line, the table and the notes, as `iob continual status` prints them.
    pub fn render(&self, suite: &ContinualSuite) -> String {
        let mut out = format!(
            "continual suite {} ({}): {} of {} chains complete, {} of {} references done\n{}",
            suite.name,
            suite.path.display(),
            self.complete_chains,
            self.chains,
            self.done_references,
            self.references,
            self.table
        );
        for note in &self.notes {
            out.push_str(note);
            out.push('\n');
        }
        out
    }
}

/// Resolves (and so validates) every task of every chain and every reference, and reads
/// what each folder holds.
pub fn suite_progress(suite: &ContinualSuite) -> Result<SuiteProgress> {
    let mut rows = vec![vec![
        "method".to_owned(),
        "seed".into(),
        "state".into(),
        "folder".into(),
    ]];
    let mut notes = Vec::new();
    let mut note_difference = |dir: &Path, config: &RunConfig, state: &RunState| {
        if matches!(state, RunState::Done { .. } | RunState::Partial { .. })
            && let Ok(Some(difference)) = config_difference(dir, config)
        {
            notes.push(format!(
                "note: {} holds a config that differs from the suite's ({difference})",
                dir.display()
            ));
        }
    };
    let n = suite.tasks.len();
    let mut complete_chains = 0;
    for &method in &suite.methods {
        for &seed in &suite.seeds {
            // The first task not both trained and evaluated, with its folder's state.
            let mut first_open = None;
            for i in 0..n {
                let config = suite.resolve(method, seed, i)?;
                let dir = suite.task_dir(method, seed, i);
                let state = run_state(&dir, config.run.total_env_steps);
                note_difference(&dir, &config, &state);
                let evaluated = dir.join(SEQUENCE_EVAL_FILE).is_file();
                if first_open.is_none() && !(matches!(state, RunState::Done { .. }) && evaluated) {
                    first_open = Some((i, state));
                }
            }
            let at = |i: usize| format!("task {} of {n} ({})", i + 1, suite.tasks[i]);
            let state = match first_open {
                None => {
                    complete_chains += 1;
                    format!("done ({n} of {n} tasks)")
                }
                Some((0, RunState::Pending)) => "pending".to_owned(),
                Some((i, RunState::Done { .. })) => format!(
                    "{}: trained; its evaluation of every task not written yet",
                    at(i)
                ),
                Some((i, state)) => format!("{}: {state}", at(i)),
            };
            rows.push(vec![
                method.name().to_owned(),
                seed.to_string(),
                state,
                suite.chain_dir(method, seed).display().to_string(),
            ]);
        }
    }
    let mut references = 0;
    let mut done_references = 0;
    if suite.reference {
        for &seed in &suite.seeds {
            for task in suite.distinct_tasks() {
                let config = suite.resolve_reference(task, seed)?;
                let dir = suite.reference_dir(task, seed);
                let state = run_state(&dir, config.run.total_env_steps);
                note_difference(&dir, &config, &state);
                references += 1;
                done_references += usize::from(matches!(state, RunState::Done { .. }));
                rows.push(vec![
                    "reference".to_owned(),
                    seed.to_string(),
                    format!("{task}: {state}"),
                    dir.display().to_string(),
                ]);
            }
        }
    }
    Ok(SuiteProgress {
        complete_chains,
        chains: suite.methods.len() * suite.seeds.len(),
        done_references,
        references,
        table: aligned_table(&rows),
        notes,
    })
}
