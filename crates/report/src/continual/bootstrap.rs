//! Bootstrap intervals of a continual report. A replicate draws each task's reference seeds
//! once, with replacement, and then every compared method's chains, with replacement, and
//! recomputes success, forgetting and FT from the draws as [`super::analyse_continual`]
//! computes them from all the chains. The methods of one call share the replicate's
//! reference draw, so that a difference of FTs carries the reference's noise once (as
//! [`crate::stats::bootstrap_forward_transfer_difference`] does for a grid).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::Chain;
use crate::stats::{forward_transfer, mean, resampled_mean};

/// One replicate's numbers of one method.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Replicate {
    pub success: f64,
    pub forgetting: f64,
    /// `None` when FT is undefined in this replicate (a task's resampled reference AUC is 1).
    pub ft: Option<f64>,
}

/// One compared method: its complete chains and the tasks its point FT averages over.
pub(crate) struct Sample<'a> {
    pub chains: &'a [Chain],
    pub ft_tasks: Vec<usize>,
}

/// `resamples` replicates of every method of `methods`, by method then replicate;
/// `reference[i]` holds task `i`'s reference AUCs (one a seed; empty without a reference).
/// Deterministic for a given `seed`.
pub(crate) fn replicates(
    methods: &[Sample<'_>],
    reference: &[Vec<f64>],
    resamples: usize,
    seed: u64,
) -> Vec<Vec<Replicate>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out: Vec<Vec<Replicate>> = methods
        .iter()
        .map(|_| Vec::with_capacity(resamples))
        .collect();
    for _ in 0..resamples {
        let reference_means: Vec<Option<f64>> = reference
            .iter()
            .map(|aucs| (!aucs.is_empty()).then(|| resampled_mean(aucs, &mut rng)))
            .collect();
        for (sample, replicates) in methods.iter().zip(&mut out) {
            let n = sample.chains.len();
            let drawn: Vec<&Chain> = (0..n)
                .map(|_| &sample.chains[rng.random_range(0..n)])
                .collect();
            let of = |value: fn(&Chain) -> f64| {
                mean(&drawn.iter().map(|c| value(c)).collect::<Vec<_>>()).unwrap_or(0.0)
            };
            let ft_per_task: Option<Vec<f64>> = sample
                .ft_tasks
                .iter()
                .map(|&i| {
                    let aucs: Vec<f64> = drawn.iter().filter_map(|c| c.aucs[i]).collect();
                    forward_transfer(mean(&aucs)?, reference_means[i]?)
                })
                .collect();
            replicates.push(Replicate {
                success: of(|c| c.success),
                forgetting: of(|c| c.forgetting),
                ft: ft_per_task.and_then(|v| mean(&v)),
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;

    fn chain(success: f64, forgetting: f64, aucs: [f64; 2]) -> Chain {
        Chain {
            seed: 1,
            dir: PathBuf::new(),
            sr: Vec::new(),
            env_steps: Vec::new(),
            success,
            forgetting,
            aucs: aucs.map(Some).to_vec(),
            dense: Vec::new(),
        }
    }

    #[test]
    fn replicates_stay_within_the_extreme_draws_and_share_the_reference() {
        let a = [chain(0.2, 0.0, [0.5, 0.2]), chain(0.6, 0.1, [0.7, 0.4])];
        let b = [chain(0.4, 0.0, [0.5, 0.2])];
        let reference = vec![vec![0.5, 0.5], vec![0.0, 0.2]];
        let methods = [
            Sample {
                chains: &a,
                ft_tasks: vec![0, 1],
            },
            Sample {
                chains: &b,
                ft_tasks: vec![0, 1],
            },
        ];
        let out = replicates(&methods, &reference, 500, 7);
        assert_eq!(out.len(), 2);
        assert!(out.iter().all(|r| r.len() == 500));
        assert_eq!(
            out,
            replicates(&methods, &reference, 500, 7),
            "deterministic"
        );
        for (ra, rb) in out[0].iter().zip(&out[1]) {
            assert!((0.2..=0.6).contains(&ra.success), "{ra:?}");
            assert!((0.0..=0.1).contains(&ra.forgetting), "{ra:?}");
            // One chain: b's success never moves, its FT only with the reference's draw.
            assert_eq!(rb.success, 0.4);
            assert!(ra.ft.is_some() && rb.ft.is_some());
        }
        // The same chains on both sides: the shared reference draw makes the FTs equal in
        // every replicate (two draws of the reference would not).
        let same = [
            Sample {
                chains: &b,
                ft_tasks: vec![0, 1],
            },
            Sample {
                chains: &b,
                ft_tasks: vec![0, 1],
            },
        ];
        let out = replicates(&same, &reference, 200, 3);
        assert_eq!(out[0], out[1]);
        assert!(
            out[0].iter().any(|r| r.ft != out[0][0].ft),
            "the reference draw varies"
        );
    }

    #[test]
    fn a_reference_that_solved_the_task_leaves_the_replicate_without_ft() {
        let a = [chain(0.5, 0.0, [0.5, 0.5])];
        let methods = [Sample {
            chains: &a,
            ft_tasks: vec![0, 1],
        }];
        let out = replicates(&methods, &[vec![0.2], vec![1.0]], 10, 1);
        assert!(out[0].iter().all(|r| r.ft.is_none() && r.success == 0.5));
        // Without that task in the FT, it is defined.
        let methods = [Sample {
            chains: &a,
            ft_tasks: vec![0],
        }];
        let out = replicates(&methods, &[vec![0.2], vec![1.0]], 10, 1);
        assert!(out[0].iter().all(|r| r.ft == Some((0.5 - 0.2) / 0.8)));
    }
}
