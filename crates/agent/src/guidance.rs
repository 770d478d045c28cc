//! Guidance-policy selection (eq. 5, eq. 6). At each state the candidates are the n source
//! policies and the current target policy; each is scored by a Monte-Carlo estimate of
//! `E_{a~π(·|s)}[min_k Q_θk(s, a) - α log π(a|s)]` with M sampled actions, and the best one
//! is the guidance policy π_g(·|s). No gradients flow through the selection.

use tch::{Device, Kind, Tensor};

use crate::ensemble::Ensemble;
use crate::policy::TanhGaussian;

/// Arithmetic used for the critic forward of the guidance scores (`agent.guidance_precision`).
pub use iob_config::GuidancePrecision as Precision;

/// Whether `device` computes bfloat16 matmuls natively: a CUDA device, or an x86 CPU with
/// AVX512-BF16 (which every CPU with AMX also has). Elsewhere libtorch emulates bf16.
pub fn native_bf16(device: Device) -> bool {
    match device {
        Device::Cuda(_) => true,
        #[cfg(target_arch = "x86_64")]
        Device::Cpu => std::arch::is_x86_feature_detected!("avx512bf16"),
        _ => false,
    }
}

/// The precision `precision` means on `device`: `Auto` becomes `Bf16` where
/// [`native_bf16`] holds and `Fp32` elsewhere; the others are kept.
pub fn resolve(precision: Precision, device: Device) -> Precision {
    match precision {
        Precision::Auto if native_bf16(device) => Precision::Bf16,
        Precision::Auto => Precision::Fp32,
        fixed => fixed,
    }
}

/// The candidate set Π^s of eq. 5 at a batch of states: `[C, B, A]` with the sources first
/// (`C = n + 1`) and the target policy last.
pub fn candidate_set(
    source_mean: &Tensor,
    source_log_std: &Tensor,
    target: &TanhGaussian,
) -> TanhGaussian {
    TanhGaussian {
        mean: Tensor::cat(&[source_mean, &target.mean.detach().unsqueeze(0)], 0),
        log_std: Tensor::cat(&[source_log_std, &target.log_std.detach().unsqueeze(0)], 0),
    }
}

/// The guidance policy π_g at each state.
#[derive(Debug)]
pub struct Guidance {
    /// Index of the chosen candidate per state, `[B]` (int64; `n` = the target policy).
    pub choice: Tensor,
    /// π_g(·|s) as pre-tanh Gaussians `[B, A]`.
    pub policy: TanhGaussian,
    /// The eq. 6 score of every candidate, `[C, B]` (the target policy last).
    pub score: Tensor,
}

/// State-action pairs per chunk of the no-grad critic forward (activations of
/// `K x CHUNK_ROWS x H` floats stay in cache).
pub const CHUNK_ROWS: i64 = 1280;

/// With bf16 scoring, states whose best two candidates are closer than this (relative to
/// the best score, at least 1 in absolute terms) are rescored in fp32, so that rounding
/// never decides a near-tie.
pub const BF16_RESCORE_MARGIN: f64 = 0.02;

/// Scores of eq. 6, `[C, B]`: `mean_m [min_k Q_θk(s, a_m) - α log π(a_m|s)]`, `a_m ~ π(·|s)`,
/// with `noise [C, M, B, A]` standard normal. All `C · M · B` actions go through the K
/// critics in one batched forward; the state part of the first layer is computed once.
pub fn scores(
    critics: &Ensemble,
    obs: &Tensor,
    candidates: &TanhGaussian,
    noise: &Tensor,
    alpha: f64,
    precision: Precision,
) -> Tensor {
    tch::no_grad(|| match resolve(precision, obs.device()) {
        Precision::Fp32 | Precision::Auto => raw_scores(critics, obs, candidates, noise, alpha),
        Precision::Bf16 => {
            let low = critics.to_kind(Kind::BFloat16);
            let mut score = raw_scores(&low, obs, candidates, noise, alpha);
            if score.size()[0] > 1 {
                let (top, _) = score.topk(2, 0, true, true);
                let best = top.get(0);
                let tolerance = best.abs().clamp_min(1.0) * BF16_RESCORE_MARGIN;
                let close = (best - top.get(1))
                    .lt_tensor(&tolerance)
                    .nonzero()
                    .squeeze_dim(-1);
                if close.numel() > 0 {
                    let sub = TanhGaussian {
                        mean: candidates.mean.index_select(1, &close),
                        log_std: candidates.log_std.index_select(1, &close),
                    };
                    let exact = raw_scores(
                        critics,
                        &obs.index_select(0, &close),
                        &sub,
                        &noise.index_select(2, &close),
                        alpha,
                    );
                    let _ = score.index_copy_(1, &close, &exact);
                }
            }
            score
        }
    })
}

/// eq. 6 scores with the critics' own precision (the Q values are compared in f32).
fn raw_scores(
    critics: &Ensemble,
    obs: &Tensor,
    candidates: &TanhGaussian,
    noise: &Tensor,
    alpha: f64,
) -> Tensor {
    let (actions, log_prob) = sampled_actions(candidates, noise);
    let q_min = critics
        .min_q_chunked(&critics.state_part(obs), &actions, CHUNK_ROWS)
        .view_as(&log_prob);
    (q_min - log_prob * alpha).mean_dim(1, false, Kind::Float)
}

/// The `M` actions per candidate and state that `noise [C, M, B, A]` draws, as
/// `[C · M, B, A]` for the critics, and their log-probabilities `[C, M, B]`.
fn sampled_actions(candidates: &TanhGaussian, noise: &Tensor) -> (Tensor, Tensor) {
    let (c, m, b, a) = {
        let s = noise.size();
        (s[0], s[1], s[2], s[3])
    };
    let per_sample = TanhGaussian {
        mean: candidates.mean.unsqueeze(1),
        log_std: candidates.log_std.unsqueeze(1),
    };
    let sample = per_sample.sample(noise);
    (sample.action.view([c * m, b, a]), sample.log_prob)
}

/// `mean_m mean_k Q_θk(s, a_m)`, `[C, B]`, with the actions [`scores`] draws from the same
/// `noise`, in fp32: the ensemble's average where eq. 8 takes its minimum, so that a
/// diagnostic can tell the members' disagreement from what they agree on.
pub fn mean_q(
    critics: &Ensemble,
    obs: &Tensor,
    candidates: &TanhGaussian,
    noise: &Tensor,
) -> Tensor {
    tch::no_grad(|| {
        let (actions, log_prob) = sampled_actions(candidates, noise);
        critics
            .forward_shared(&critics.state_part(obs), &actions)
            .mean_dim(0, false, Kind::Float)
            .view_as(&log_prob)
            .mean_dim(1, false, Kind::Float)
    })
}

/// π_g(·|s) = argmax over the candidates of the eq. 6 scores (with `margin` > 0, see
/// [`choose`]).
pub fn select(
    critics: &Ensemble,
    obs: &Tensor,
    candidates: &TanhGaussian,
    noise: &Tensor,
    alpha: f64,
    precision: Precision,
    margin: f64,
) -> Guidance {
    let score = scores(critics, obs, candidates, noise, alpha, precision);
    let choice = choose(&score, margin);
    gather(candidates, choice, score)
}

/// The candidate each state's guidance is, `[B]`, from the scores `[C, B]` (target policy
/// last). `margin` 0 is eq. 6: the argmax. With `margin` m > 0 (`agent.guidance_margin`,
/// a departure) the argmax is kept only where it beats the target policy by more than
/// m·|score(π_tar)|; elsewhere the target policy is the guidance.
pub fn choose(score: &Tensor, margin: f64) -> Tensor {
    let best = score.argmax(0, false);
    if margin == 0.0 {
        return best;
    }
    tch::no_grad(|| {
        let last = score.size()[0] - 1;
        let target = score.get(last);
        let clear = (score.amax(0, false) - &target).gt_tensor(&(target.abs() * margin));
        best.where_self(&clear, &best.full_like(last))
    })
}

/// [`choose`] at one state, on plain scores (one per candidate, the target policy last):
/// the first argmax, kept only where it clears the margin. For readers of eq. 6 outside
/// the update (`iob sources probe`).
pub fn choose_at(scores: &[f64], margin: f64) -> usize {
    let last = scores.len() - 1;
    let best = (0..scores.len()).fold(0, |b, i| if scores[i] > scores[b] { i } else { b });
    let target = scores[last];
    if margin == 0.0 || scores[best] - target > target.abs() * margin {
        best
    } else {
        last
    }
}

/// The chosen candidate's Gaussian at each state.
pub fn gather(candidates: &TanhGaussian, choice: Tensor, score: Tensor) -> Guidance {
    let size = candidates.mean.size();
    let index = choice
        .view([1, size[1], 1])
        .expand([1, size[1], size[2]], false);
    let pick = |t: &Tensor| t.gather(0, &index, false).squeeze_dim(0);
    Guidance {
        policy: TanhGaussian {
            mean: pick(&candidates.mean),
            log_std: pick(&candidates.log_std),
        },
        choice,
        score,
    }
}

/// The state-dependent weight of the authors' CUP code (`agent.beta_mode = "advantage"`),
/// `[B]`: `w(s) = min(score(π_g) − score(π_tar), cap · |score(π_tar)|)`, π_g the
/// candidate `choice` names at each state. Zero where the target policy is the guidance;
/// never negative, as the chosen candidate is the argmax or the target policy.
pub fn advantage_weight(score: &Tensor, choice: &Tensor, cap: f64) -> Tensor {
    tch::no_grad(|| {
        let target = score.get(score.size()[0] - 1);
        let chosen = score.gather(0, &choice.unsqueeze(0), false).squeeze_dim(0);
        (chosen - &target).minimum(&(target.abs() * cap))
    })
}

/// Mean over states of the best minus the second-best eq. 6 score: how clearly the
/// guidance is decided (0 with a single candidate).
pub fn score_margin(score: &Tensor) -> f64 {
    if score.size()[0] < 2 {
        return 0.0;
    }
    let (top, _) = score.topk(2, 0, true, true);
    (top.get(0) - top.get(1))
        .mean(Kind::Float)
        .double_value(&[])
}

/// Fraction of states whose guidance was each candidate (Figure 5).
pub fn selection_fractions(choice: &Tensor, candidates: usize) -> Vec<f64> {
    let counts: Vec<i64> = Vec::try_from(
        choice
            .to_device(tch::Device::Cpu)
            .bincount::<Tensor>(None, candidates as i64),
    )
    .expect("bincount is int64");
    let total = choice.numel().max(1) as f64;
    counts.iter().map(|&c| c as f64 / total).collect()
}

#[cfg(test)]
mod tests {
    use tch::Device;

    use super::*;
    use crate::rng::{normal, rng_for};

    /// Two members with `Q(s, a) = a` and `Q(s, a) = a + 1` (so `min_k Q = a`), built from
    /// ReLU units: `h = [relu(a), relu(-a)]`, `Q = h_0 - h_1 (+ 1)`.
    fn known_q() -> Ensemble {
        let mut q = Ensemble::new(2, 1, 1, &[2, 2], &mut rng_for(0, 0), Device::Cpu);
        let values: Vec<Vec<f32>> = vec![
            vec![0.0; 4],                                 // w_state [2, 1, 2]
            vec![1.0, -1.0, 1.0, -1.0],                   // w_action [2, 1, 2]
            vec![0.0; 4],                                 // b_first [2, 1, 2]
            vec![1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0], // identity [2, 2, 2]
            vec![0.0; 4],                                 // bias [2, 1, 2]
            vec![1.0, -1.0, 1.0, -1.0],                   // out [2, 2, 1]
            vec![0.0, 1.0],                               // out bias [2, 1, 1]
        ];
        for (p, v) in q.params_mut().into_iter().zip(values) {
            let shape = p.size();
            tch::no_grad(|| p.copy_(&Tensor::from_slice(&v).view(shape.as_slice())));
        }
        q
    }

    fn gaussians(mean: &[f32], log_std: &[f32]) -> TanhGaussian {
        // 3 candidates x 4 states x 1 action dimension.
        TanhGaussian {
            mean: Tensor::from_slice(mean).view([3, 4, 1]),
            log_std: Tensor::from_slice(log_std).view([3, 4, 1]),
        }
    }

    #[test]
    fn auto_precision_is_bf16_only_where_the_hardware_has_it() {
        let cpu = resolve(Precision::Auto, Device::Cpu);
        let expected = if native_bf16(Device::Cpu) {
            Precision::Bf16
        } else {
            Precision::Fp32
        };
        assert_eq!(cpu, expected);
        assert_eq!(resolve(Precision::Auto, Device::Cuda(0)), Precision::Bf16);
        for fixed in [Precision::Fp32, Precision::Bf16] {
            assert_eq!(
                resolve(fixed, Device::Cpu),
                fixed,
                "an explicit choice is kept"
            );
        }
        assert_eq!("auto".parse::<Precision>(), Ok(Precision::Auto));
    }

    #[test]
    fn the_advantage_weight_is_the_capped_margin_over_the_target_and_zero_where_it_wins() {
        // Scores [C = 3, B = 3]: source 0 wins state 0, source 1 state 1, the target state 2.
        let score =
            Tensor::from_slice(&[3.0f32, 2.0, 0.0, 1.0, 5.0, 0.0, 1.0, 4.0, 10.0]).view([3, 3]);
        let w: Vec<f32> =
            Vec::try_from(advantage_weight(&score, &choose(&score, 0.0), 0.5)).unwrap();
        // min(best - target, 0.5 |target|): min(2, 0.5) and min(1, 2); 0 where the target wins.
        assert_eq!(w, [0.5, 1.0, 0.0]);
        // Best minus second: 2, 1 and 10.
        assert!((score_margin(&score) - 13.0 / 3.0).abs() < 1e-6);
        assert_eq!(score_margin(&score.narrow(0, 0, 1)), 0.0);
    }

    #[test]
    fn a_margin_keeps_the_target_policy_where_a_source_wins_by_too_little() {
        // The scores above: source 0 beats the target by 2 at state 0 (target 1), source 1
        // by 1 at state 1 (target 4), the target wins state 2.
        let score =
            Tensor::from_slice(&[3.0f32, 2.0, 0.0, 1.0, 5.0, 0.0, 1.0, 4.0, 10.0]).view([3, 3]);
        let picks = |m: f64| Vec::<i64>::try_from(choose(&score, m)).unwrap();
        assert_eq!(picks(0.0), [0, 1, 2], "no margin: eq. 6's argmax");
        assert_eq!(
            picks(0.3),
            [0, 2, 2],
            "1 > 0.3 * 4 fails, 2 > 0.3 * 1 holds"
        );
        assert_eq!(picks(2.5), [2, 2, 2]);
        // The one-state form agrees with the batched one, state by state.
        let columns: Vec<Vec<f64>> = (0..3)
            .map(|b| (0..3).map(|c| score.double_value(&[c, b])).collect())
            .collect();
        for m in [0.0, 0.3, 2.5] {
            let one: Vec<i64> = columns.iter().map(|s| choose_at(s, m) as i64).collect();
            assert_eq!(one, picks(m), "margin {m}");
        }
        // Eq. 6's argmax at margin 0 even where the scores tie (the first candidate) or are
        // negative; a margin reads |score(π_tar)|: 0.5 > 0.1 * 2.5 holds, a tie never does.
        let tied = Tensor::from_slice(&[-3.0f32, -2.0, -3.0, -2.5]).view([2, 2]);
        assert_eq!(Vec::<i64>::try_from(choose(&tied, 0.0)).unwrap(), [0, 0]);
        assert_eq!(Vec::<i64>::try_from(choose(&tied, 0.1)).unwrap(), [1, 0]);
        assert_eq!(
            (choose_at(&[-3.0, -3.0], 0.0), choose_at(&[-2.0, -2.5], 0.0)),
            (0, 0)
        );
        assert_eq!(
            (choose_at(&[-3.0, -3.0], 0.1), choose_at(&[-2.0, -2.5], 0.1)),
            (1, 0)
        );
        // The state-dependent weight follows the choice: none where the margin kept π_tar.
        let w: Vec<f32> =
            Vec::try_from(advantage_weight(&score, &choose(&score, 0.3), 0.5)).unwrap();
        assert_eq!(w, [0.5, 0.0, 0.0]);
    }

    #[test]
    fn the_mean_q_averages_the_members_on_the_scores_own_actions() {
        // known_q's members are Q = a and Q = a + 1: their minimum is a, their mean a + 0.5.
        let q = known_q();
        let obs = Tensor::zeros([4, 1], (Kind::Float, Device::Cpu));
        let cands = gaussians(&[0.3; 12], &[-1.0; 12]);
        let noise = normal(&mut rng_for(2, 0), &[3, 8, 4, 1], Device::Cpu);
        let min_q = scores(&q, &obs, &cands, &noise, 0.0, Precision::Fp32);
        let mean = mean_q(&q, &obs, &cands, &noise);
        assert_eq!(mean.size(), [3, 4]);
        let gap: Vec<f32> = Vec::try_from((mean - min_q).view([-1])).unwrap();
        assert!(gap.iter().all(|g| (g - 0.5).abs() < 1e-6), "{gap:?}");
    }

    #[test]
    fn guidance_picks_the_candidate_a_known_q_prefers() {
        let q = known_q();
        let obs = Tensor::zeros([4, 1], (Kind::Float, Device::Cpu));
        // State 0: source 0 pushes a -> +1 (best under Q = a). State 1: source 1 does.
        // State 2: both sources push to -1, the target policy stays at 0 (best).
        // State 3: all means 0; with a large α the widest (highest-entropy) one wins: source 0.
        let cands = gaussians(
            &[
                2.0, -2.0, -2.0, 0.0, /* source 1 */ -2.0, 2.0, -2.0, 0.0,
                /* target */ 0.0, 0.0, 0.0, 0.0,
            ],
            &[
                -3.0, -3.0, -3.0, -0.5, -3.0, -3.0, -3.0, -3.0, -3.0, -3.0, -3.0, -1.5,
            ],
        );
        let noise = normal(&mut rng_for(1, 0), &[3, 200, 4, 1], Device::Cpu);
        let greedy = select(&q, &obs, &cands, &noise, 0.0, Precision::Fp32, 0.0);
        let choice: Vec<i64> = Vec::try_from(&greedy.choice).unwrap();
        assert_eq!(&choice[..3], &[0, 1, 2]);
        let entropic = select(&q, &obs, &cands, &noise, 10.0, Precision::Fp32, 0.0);
        assert_eq!(entropic.choice.int64_value(&[3]), 0);
        // π_g is the chosen candidate's Gaussian, state by state.
        let mean: Vec<f32> = Vec::try_from(greedy.policy.mean.view([-1])).unwrap();
        assert_eq!(&mean[..3], &[2.0, 2.0, 0.0]);
        assert_eq!(
            selection_fractions(&greedy.choice, 3).iter().sum::<f64>(),
            1.0
        );
        // bf16 scoring agrees on these clear-cut states.
        let low = select(&q, &obs, &cands, &noise, 0.0, Precision::Bf16, 0.0);
        assert_eq!(Vec::<i64>::try_from(&low.choice).unwrap()[..3], [0, 1, 2]);
    }
}
