//! The numbers of a report: the AUC of a run, forward transfer, its percentile-bootstrap
//! interval over seeds, and the t-interval of the learning-curve bands.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::runs::Evaluation;

/// Bootstrap resamples per interval.
pub const RESAMPLES: usize = 10_000;
/// Seed of every bootstrap, so that a report is reproducible.
pub const BOOTSTRAP_SEED: u64 = 0x10B_5EED;
/// Coverage of every interval in a report.
pub const COVERAGE: f64 = 0.90;

/// Normalised area under a run's success curve over its budget: the mean success rate of
/// its evaluations at env steps in (0, `budget`]. Evaluations are evenly spaced, so this is
/// the area under the step curve divided by the budget (as Continual World computes it).
/// The first evaluation at or past the budget counts as the one at the budget: several
/// environments stepping together can overshoot it by a few steps. `None` without any
/// evaluation in the budget.
pub fn auc(evaluations: &[Evaluation], budget: u64) -> Option<f64> {
    mean_over_budget(evaluations, budget, |e| e.success_rate)
}

/// The mean evaluation return over the same evaluations as [`auc`]. Beside the AUC it
/// tells whether the successes are the ones the reward pays for: on hammer-v3 a policy can
/// knock the nail in without the grip the reward asks for, and then succeeds at the return
/// of a failing one (docs/transfer.md).
pub fn mean_return(evaluations: &[Evaluation], budget: u64) -> Option<f64> {
    mean_over_budget(evaluations, budget, |e| e.mean_return)
}

fn mean_over_budget(
    evaluations: &[Evaluation],
    budget: u64,
    value: impl Fn(&Evaluation) -> f64,
) -> Option<f64> {
    let mut in_budget = Vec::new();
    for e in evaluations.iter().filter(|e| e.env_step > 0) {
        in_budget.push(value(e));
        if e.env_step >= budget {
            break;
        }
    }
    mean(&in_budget)
}

pub fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// The median (the mean of the two middle values for an even count); `None` when empty.
pub fn median(values: &[f64]) -> Option<f64> {
    let mut sorted = values.to_vec();
    sorted.sort_unstable_by(f64::total_cmp);
    let n = sorted.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(sorted[n / 2]),
        _ => Some((sorted[n / 2 - 1] + sorted[n / 2]) / 2.0),
    }
}

/// Spearman's rank correlation of paired samples: Pearson's correlation of their ranks,
/// ties given their mean rank. `None` for fewer than three pairs, unequal lengths, or a
/// side whose values are all equal (no order to correlate).
pub fn spearman(xs: &[f64], ys: &[f64]) -> Option<f64> {
    if xs.len() != ys.len() || xs.len() < 3 {
        return None;
    }
    let (rx, ry) = (ranks(xs), ranks(ys));
    let (mx, my) = (mean(&rx)?, mean(&ry)?);
    let covariance: f64 = rx.iter().zip(&ry).map(|(a, b)| (a - mx) * (b - my)).sum();
    let spread = |r: &[f64], m: f64| r.iter().map(|v| (v - m).powi(2)).sum::<f64>().sqrt();
    let scale = spread(&rx, mx) * spread(&ry, my);
    (scale > 0.0).then(|| covariance / scale)
}

/// Ranks from 0, ties sharing the mean of the ranks they span.
fn ranks(values: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_unstable_by(|&a, &b| values[a].total_cmp(&values[b]));
    let mut ranks = vec![0.0; values.len()];
    let mut start = 0;
    while start < order.len() {
        let mut end = start;
        while end + 1 < order.len() && values[order[end + 1]] == values[order[start]] {
            end += 1;
        }
        for &i in &order[start..=end] {
            ranks[i] = (start + end) as f64 / 2.0;
        }
        start = end + 1;
    }
    ranks
}

/// Bootstrap replicates of an average over tasks, from each task's replicates (all of
/// length [`RESAMPLES`]): tasks are independent, so the mean of the k-th replicate of every
/// task is a replicate of the average; one undefined on any task is undefined.
pub fn average_replicates(per_task: &[&[Option<f64>]]) -> Vec<Option<f64>> {
    (0..RESAMPLES)
        .map(|k| {
            let values: Option<Vec<f64>> = per_task.iter().map(|task| task[k]).collect();
            values.and_then(|v| mean(&v))
        })
        .collect()
}

/// Forward transfer (Wolczyk et al. 2021): `(auc - reference) / (1 - reference)`; `None`
/// when the reference's AUC is 1 (nothing left to improve on).
pub fn forward_transfer(auc: f64, reference_auc: f64) -> Option<f64> {
    (reference_auc < 1.0).then(|| (auc - reference_auc) / (1.0 - reference_auc))
}

/// Bootstrap replicates of the forward transfer of `method` (one AUC per seed) over
/// `reference` (one AUC per seed): each replicate resamples both sets of seeds,
/// independently and with replacement, and recomputes FT from the means. A replicate whose
/// reference mean is 1 has no FT and is `None`. Deterministic for a given `seed`.
pub fn bootstrap_forward_transfer(
    method: &[f64],
    reference: &[f64],
    resamples: usize,
    seed: u64,
) -> Vec<Option<f64>> {
    assert!(
        !method.is_empty() && !reference.is_empty(),
        "bootstrap needs at least one seed on each side"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..resamples)
        .map(|_| {
            let m = resampled_mean(method, &mut rng);
            let r = resampled_mean(reference, &mut rng);
            forward_transfer(m, r)
        })
        .collect()
}

/// Bootstrap replicates of FT(`method`) − FT(`baseline`) over the same `reference` (one AUC
/// per seed each): each replicate resamples the three sets of seeds independently and with
/// replacement, and both FTs share the replicate's reference mean, so that the reference's
/// own noise, common to both, does not widen the interval. `None` where the reference mean
/// is 1. Deterministic for a given `seed`.
pub fn bootstrap_forward_transfer_difference(
    method: &[f64],
    baseline: &[f64],
    reference: &[f64],
    resamples: usize,
    seed: u64,
) -> Vec<Option<f64>> {
    assert!(
        !method.is_empty() && !baseline.is_empty() && !reference.is_empty(),
        "bootstrap needs at least one seed on each side"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..resamples)
        .map(|_| {
            let m = resampled_mean(method, &mut rng);
            let b = resampled_mean(baseline, &mut rng);
            let r = resampled_mean(reference, &mut rng);
            Some(forward_transfer(m, r)? - forward_transfer(b, r)?)
        })
        .collect()
}

/// The mean of `values.len()` draws from `values` with replacement.
pub(crate) fn resampled_mean(values: &[f64], rng: &mut ChaCha8Rng) -> f64 {
    (0..values.len())
        .map(|_| values[rng.random_range(0..values.len())])
        .sum::<f64>()
        / values.len() as f64
}

/// The central percentile interval of `samples` with the given coverage (linear
/// interpolation between order statistics); `None` when there are no samples.
pub fn percentile_interval(samples: &[f64], coverage: f64) -> Option<[f64; 2]> {
    if samples.is_empty() {
        return None;
    }
    let mut sorted = samples.to_vec();
    sorted.sort_unstable_by(f64::total_cmp);
    let tail = (1.0 - coverage) / 2.0;
    Some([quantile(&sorted, tail), quantile(&sorted, 1.0 - tail)])
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    let position = q * (sorted.len() - 1) as f64;
    let (below, above) = (position.floor() as usize, position.ceil() as usize);
    sorted[below] + (sorted[above] - sorted[below]) * (position - below as f64)
}

/// Mean of `values` with its two-sided 90% Student-t interval (`None` for no values; the
/// point itself for one value).
pub fn t_interval(values: &[f64]) -> Option<(f64, [f64; 2])> {
    let m = mean(values)?;
    let n = values.len();
    if n == 1 {
        return Some((m, [m, m]));
    }
    let variance = values.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1) as f64;
    let half = student_t_95(n - 1) * (variance / n as f64).sqrt();
    Some((m, [m - half, m + half]))
}

/// The two-sided 90% Welch interval of mean(`a`) − mean(`b`): Student's t with the
/// Welch–Satterthwaite degrees of freedom (rounded down, at least 1), the two samples'
/// variances not assumed equal. `None` when either side has fewer than two values, since
/// its variance is then unknown. With three seeds a side the percentile bootstrap draws
/// from ten distinct resamples a side and under-covers; this interval does not.
pub fn welch_interval(a: &[f64], b: &[f64]) -> Option<[f64; 2]> {
    if a.len() < 2 || b.len() < 2 {
        return None;
    }
    let moments = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64;
        (m, var / v.len() as f64)
    };
    let ((ma, sa), (mb, sb)) = (moments(a), moments(b));
    let difference = ma - mb;
    let se2 = sa + sb;
    if se2 == 0.0 {
        return Some([difference, difference]);
    }
    let df = se2.powi(2) / (sa.powi(2) / (a.len() - 1) as f64 + sb.powi(2) / (b.len() - 1) as f64);
    let half = student_t_95((df.floor() as usize).max(1)) * se2.sqrt();
    Some([difference - half, difference + half])
}

/// The 95th percentile of Student's t with `df` degrees of freedom (`df` >= 1): a table up
/// to 30, then the Cornish-Fisher expansion (error below 1e-4 there).
pub fn student_t_95(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        6.313752, 2.919986, 2.353363, 2.131847, 2.015048, 1.943180, 1.894579, 1.859548, 1.833113,
        1.812461, 1.795885, 1.782288, 1.770933, 1.761310, 1.753050, 1.745884, 1.739607, 1.734064,
        1.729133, 1.724718, 1.720743, 1.717144, 1.713872, 1.710882, 1.708141, 1.705618, 1.703288,
        1.701131, 1.699127, 1.697261,
    ];
    assert!(df >= 1, "Student's t needs at least one degree of freedom");
    if df <= TABLE.len() {
        return TABLE[df - 1];
    }
    let (z, nu) = (1.644_853_626_951_472_f64, df as f64);
    z + (z.powi(3) + z) / (4.0 * nu)
        + (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / (96.0 * nu * nu)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curve(points: &[(u64, f64)]) -> Vec<Evaluation> {
        points
            .iter()
            .map(|&(env_step, success_rate)| Evaluation {
                env_step,
                success_rate,
                mean_return: 100.0 * success_rate,
            })
            .collect()
    }

    #[test]
    fn auc_is_the_mean_success_over_the_budget() {
        // Evaluations every 100 steps of a 400-step budget; the one at step 0 is not in
        // (0, 400] and the one after the budget neither.
        let c = curve(&[
            (0, 1.0),
            (100, 0.0),
            (200, 0.5),
            (300, 0.5),
            (400, 1.0),
            (500, 1.0),
        ]);
        assert_eq!(auc(&c, 400), Some(0.5));
        // An unfinished run: the mean of what it has.
        assert_eq!(auc(&c[..3], 400), Some(0.25));
        // A final evaluation 2 steps past the budget stands for the budget's end.
        let c = curve(&[(200, 0.0), (402, 1.0), (600, 0.0)]);
        assert_eq!(auc(&c, 400), Some(0.5));
        assert_eq!(auc(&curve(&[(0, 1.0)]), 400), None);
    }

    #[test]
    fn mean_return_averages_the_same_evaluations_as_the_auc() {
        // `curve` sets each return to 100 × the success rate.
        let c = curve(&[(0, 1.0), (100, 0.0), (200, 0.5), (402, 1.0), (500, 1.0)]);
        assert_eq!(mean_return(&c, 400), Some(50.0));
        assert_eq!(mean_return(&c[..1], 400), None);
    }

    #[test]
    fn welch_interval_matches_a_hand_computed_one_and_needs_two_values_a_side() {
        // a: mean 2, variance 1 (se² 1/3); b: no spread; df = (1/3)² / ((1/3)² / 2) = 2.
        let [lo, hi] = welch_interval(&[1.0, 2.0, 3.0], &[0.0, 0.0, 0.0]).unwrap();
        let half = 2.919986 * (1.0_f64 / 3.0).sqrt();
        assert!((lo - (2.0 - half)).abs() < 1e-9 && (hi - (2.0 + half)).abs() < 1e-9);
        // The same values on both sides: se² = 2 · (0.07 / 3) / 3, df = 4.
        let [lo, hi] = welch_interval(&[0.4, 0.7, 0.6], &[0.7, 0.4, 0.6]).unwrap();
        let half = 2.131847 * (2.0 * 0.07 / 9.0_f64).sqrt();
        assert!(
            (lo + half).abs() < 1e-9 && (hi - half).abs() < 1e-9,
            "{lo} {hi}"
        );
        assert_eq!(welch_interval(&[0.5], &[0.1, 0.2]), None);
        assert_eq!(welch_interval(&[0.5, 0.5], &[0.1, 0.1]), Some([0.4, 0.4]));
    }

    #[test]
    fn forward_transfer_matches_hand_computed_values() {
        assert_eq!(forward_transfer(0.75, 0.5), Some(0.5));
        assert_eq!(forward_transfer(0.25, 0.5), Some(-0.5));
        assert_eq!(forward_transfer(0.8, 0.0), Some(0.8));
        assert_eq!(forward_transfer(0.9, 1.0), None);
    }

    #[test]
    fn bootstrap_interval_contains_the_point_and_is_reproducible() {
        let method = [0.6, 0.7, 0.8, 0.75, 0.65];
        let reference = [0.2, 0.3, 0.4];
        let point = forward_transfer(mean(&method).unwrap(), mean(&reference).unwrap()).unwrap();
        let samples = bootstrap_forward_transfer(&method, &reference, RESAMPLES, BOOTSTRAP_SEED);
        assert_eq!(samples.len(), RESAMPLES);
        let samples: Vec<f64> = samples.into_iter().map(Option::unwrap).collect();
        let [lo, hi] = percentile_interval(&samples, COVERAGE).unwrap();
        assert!(lo < point && point < hi, "{lo} < {point} < {hi}");
        // Every replicate lies between the FTs of the extreme resamples.
        let extreme_lo = forward_transfer(0.6, 0.4).unwrap();
        let extreme_hi = forward_transfer(0.8, 0.2).unwrap();
        assert!(extreme_lo <= lo && hi <= extreme_hi);
        let again = bootstrap_forward_transfer(&method, &reference, RESAMPLES, BOOTSTRAP_SEED);
        let again: Vec<f64> = again.into_iter().map(Option::unwrap).collect();
        assert_eq!(samples, again);
        let other = bootstrap_forward_transfer(&method, &reference, RESAMPLES, 1);
        assert_ne!(
            samples,
            other.into_iter().map(Option::unwrap).collect::<Vec<_>>()
        );
    }

    #[test]
    fn bootstrap_of_one_seed_each_is_the_point_and_marks_undefined_replicates() {
        let samples = bootstrap_forward_transfer(&[0.75], &[0.5], 50, 3);
        assert!(samples.iter().all(|s| *s == Some(0.5)));
        // Reference seeds with AUC 1 and 0.5: resamples of two 1s have no FT.
        let samples = bootstrap_forward_transfer(&[0.9], &[1.0, 0.5], 1000, 3);
        let undefined = samples.iter().filter(|s| s.is_none()).count();
        assert!(
            (150..350).contains(&undefined),
            "{undefined} of 1000, expected ~250"
        );
    }

    #[test]
    fn difference_bootstrap_shares_the_reference_resample() {
        // Method and baseline with no spread: every replicate's difference comes from the
        // shared reference mean r alone, 0.2 / (1 − r) with r in {0, 0.25, 0.5}.
        let samples =
            bootstrap_forward_transfer_difference(&[0.6; 3], &[0.4; 4], &[0.0, 0.5], 2000, 7);
        let values: Vec<f64> = samples.iter().map(|s| s.unwrap()).collect();
        for v in &values {
            assert!(
                [0.2, 0.2 / 0.75, 0.4].iter().any(|x| (v - x).abs() < 1e-12),
                "{v}"
            );
        }
        assert!(values.iter().any(|v| (v - 0.4).abs() < 1e-12));
        // A method equal to its baseline seed for seed still spreads around 0 (the two
        // sets are resampled independently), symmetrically.
        let aucs = [0.1, 0.5, 0.9];
        let samples = bootstrap_forward_transfer_difference(&aucs, &aucs, &[0.2], RESAMPLES, 7);
        let values: Vec<f64> = samples.into_iter().map(Option::unwrap).collect();
        let [lo, hi] = percentile_interval(&values, COVERAGE).unwrap();
        assert!(lo < 0.0 && 0.0 < hi && (lo + hi).abs() < 0.05, "{lo} {hi}");
        // A reference that solved the task leaves the replicate undefined.
        let samples = bootstrap_forward_transfer_difference(&[0.5], &[0.5], &[1.0], 10, 7);
        assert!(samples.iter().all(Option::is_none));
    }

    #[test]
    fn percentile_interval_interpolates() {
        let samples: Vec<f64> = (0..=100).map(f64::from).collect();
        let [lo, hi] = percentile_interval(&samples, 0.9).unwrap();
        assert!(
            (lo - 5.0).abs() < 1e-9 && (hi - 95.0).abs() < 1e-9,
            "{lo} {hi}"
        );
        assert_eq!(percentile_interval(&[2.0, 0.0], 0.5), Some([0.5, 1.5]));
        assert_eq!(percentile_interval(&[], 0.9), None);
    }

    #[test]
    fn t_interval_and_quantiles() {
        let (m, [lo, hi]) = t_interval(&[0.2, 0.4, 0.6]).unwrap();
        // sd = 0.2, se = 0.2 / sqrt(3), t(0.95, 2) = 2.919986.
        let half = 2.919986 * 0.2 / 3f64.sqrt();
        assert!((m - 0.4).abs() < 1e-12);
        assert!((lo - (0.4 - half)).abs() < 1e-12 && (hi - (0.4 + half)).abs() < 1e-12);
        assert_eq!(t_interval(&[0.3]), Some((0.3, [0.3, 0.3])));
        assert_eq!(t_interval(&[]), None);
        assert!((student_t_95(40) - 1.683851).abs() < 1e-4);
        assert!((student_t_95(120) - 1.657651).abs() < 1e-4);
        assert!((student_t_95(31) - 1.695519).abs() < 1e-4);
    }

    #[test]
    fn average_replicates_mean_each_resample_and_leave_undefined_ones_out() {
        let a: Vec<Option<f64>> = (0..RESAMPLES).map(|k| Some(k as f64)).collect();
        let mut b: Vec<Option<f64>> = vec![Some(1.0); RESAMPLES];
        b[3] = None;
        let average = average_replicates(&[&a, &b]);
        assert_eq!(average.len(), RESAMPLES);
        assert_eq!(average[0], Some(0.5));
        assert_eq!(average[2], Some(1.5));
        assert_eq!(average[3], None);
        assert_eq!(average[RESAMPLES - 1], Some(RESAMPLES as f64 / 2.0));
    }

    #[test]
    fn median_and_spearman() {
        assert_eq!(median(&[]), None);
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), Some(2.5));

        let close = |rho: Option<f64>, want: f64| (rho.unwrap() - want).abs() < 1e-12;
        assert!(close(spearman(&[1.0, 2.0, 3.0], &[10.0, 20.0, 90.0]), 1.0));
        assert!(close(spearman(&[1.0, 2.0, 3.0], &[5.0, 4.0, -1.0]), -1.0));
        // Ties share their mean rank: x ranks 0, 1.5, 1.5, 3 against y ranks 0, 1, 2, 3.
        let rho = spearman(&[0.1, 0.5, 0.5, 0.9], &[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert!((rho - 4.5 / (4.5f64 * 5.0).sqrt()).abs() < 1e-12, "{rho}");
        // Nothing to rank: a constant side, too few pairs, unequal lengths.
        assert_eq!(spearman(&[0.0, 0.0, 0.0], &[1.0, 2.0, 3.0]), None);
        assert_eq!(spearman(&[1.0, 2.0], &[1.0, 2.0]), None);
        assert_eq!(spearman(&[1.0, 2.0, 3.0], &[1.0, 2.0]), None);
    }
}
