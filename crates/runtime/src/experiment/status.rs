//! The plan of a grid as a table: `iob experiment status`, and what `iob experiment run` prints.

use anyhow::Result;

use super::plan::{Action, GridFilter, PlannedRun, RunState, run_state, stored_config_difference};
use super::suite::Suite;

/// The plan as a table: seed, target, method, state, folder (and, for a dry run, what
/// would be done).
pub(super) fn plan_table(plans: &[(PlannedRun, RunState, Action)], with_action: bool) -> String {
    let mut rows = vec![vec![
        "seed".to_owned(),
        "target".into(),
        "method".into(),
        "state".into(),
    ]];
    if with_action {
        rows[0].push("action".into());
    }
    rows[0].push("folder".into());
    for (run, state, action) in plans {
        let mut row = vec![
            run.seed.to_string(),
            run.target.clone(),
            run.method.clone(),
            state.to_string(),
        ];
        if with_action {
            row.push(action.describe().into());
        }
        row.push(run.dir.display().to_string());
        rows.push(row);
    }
    aligned_table(&rows)
}

/// Rows of cells as text, each column padded to its widest cell (the last left ragged).
pub(crate) fn aligned_table(rows: &[Vec<String>]) -> String {
    let columns = rows.first().map_or(0, Vec::len);
    let widths: Vec<usize> = (0..columns)
        .map(|c| rows.iter().map(|r| r[c].len()).max().unwrap_or(0))
        .collect();
    let mut out = String::new();
    for row in rows {
        let cells: Vec<String> = row
            .iter()
            .zip(&widths)
            .enumerate()
            .map(|(c, (cell, w))| {
                if c + 1 == columns {
                    cell.clone()
                } else {
                    format!("{cell:<w$}")
                }
            })
            .collect();
        out.push_str(&cells.join("  "));
        out.push('\n');
    }
    out
}

pub(super) fn count_states(plans: &[(PlannedRun, RunState, Action)]) -> String {
    let count = |f: fn(&RunState) -> bool| plans.iter().filter(|(_, s, _)| f(s)).count();
    format!(
        "{} runs ({} done, {} partial, {} pending)",
        plans.len(),
        count(|s| matches!(s, RunState::Done { .. })),
        count(|s| matches!(s, RunState::Partial { .. } | RunState::Running { .. })),
        count(|s| matches!(s, RunState::Pending | RunState::Crashed)),
    )
}

/// `iob experiment status`: the table of every selected run, its folder and state.
pub fn status_table(suite: &Suite, filter: &GridFilter) -> Result<String> {
    let runs = suite.runs(filter)?;
    let plans: Vec<_> = runs
        .into_iter()
        .map(|run| {
            let state = run_state(&run.dir, run.config.run.total_env_steps);
            (run, state, Action::Skip)
        })
        .collect();
    let mut out = format!(
        "suite {} ({}): {}\n{}",
        suite.name,
        suite.path.display(),
        count_states(&plans),
        plan_table(&plans, false)
    );
    for (run, state, _) in &plans {
        if matches!(state, RunState::Done { .. } | RunState::Partial { .. })
            && let Ok(Some(difference)) = stored_config_difference(run)
        {
            out.push_str(&format!(
                "note: {} holds a config that differs from the suite's ({difference})\n",
                run.dir.display()
            ));
        }
    }
    Ok(out)
}
