//! The tanh-Gaussian policy distribution (SAC): a diagonal Gaussian over pre-tanh actions
//! `u`, squashed by `a = tanh(u)` into `[-1, 1]^A`.
//!
//! All candidates of eq. 6 (sources and the target policy) are represented the same way, by
//! their pre-tanh mean and log-std, which is also what the replay buffer caches.

use tch::Tensor;

const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;
const LN_2: f64 = std::f64::consts::LN_2;

/// A batch of diagonal Gaussians over pre-tanh actions; the last dimension is the action.
#[derive(Debug)]
pub struct TanhGaussian {
    pub mean: Tensor,
    pub log_std: Tensor,
}

/// Maps an unbounded network output smoothly into `[min, max]` (tanh rescaling), so the
/// gradient never vanishes abruptly as it would with a hard clamp.
pub fn bound_log_std(raw: &Tensor, min: f64, max: f64) -> Tensor {
    (raw.tanh() + 1.0) * (0.5 * (max - min)) + min
}

/// `log(1 - tanh(u)^2)`, computed as `2 (ln 2 - u - softplus(-2u))`, which is exact and
/// finite for all `u` (the naive form is `-inf` once `tanh(u)` rounds to ±1).
pub fn log1m_tanh_sq(u: &Tensor) -> Tensor {
    ((u * -2.0).softplus() + u - LN_2) * -2.0
}

/// The Gaussian log-density of `u` when `u = mean + exp(log_std) * noise`, written in the
/// noise so no division by a tiny std happens: `sum_i -noise_i^2 / 2 - log_std_i - ln(2π)/2`.
pub fn gaussian_log_prob_from_noise(noise: &Tensor, log_std: &Tensor) -> Tensor {
    (noise.square() * -0.5 - log_std - HALF_LN_2PI).sum_dim_intlist(-1, false, tch::Kind::Float)
}

/// A reparameterised sample: `(a, log π(a|s))` with the tanh change of variables
/// `log π(a) = log N(u) - sum_i log(1 - tanh(u_i)^2)`.
pub struct Sample {
    pub action: Tensor,
    pub log_prob: Tensor,
}

impl TanhGaussian {
    /// Samples with the given standard-normal `noise`, broadcast against mean and log-std
    /// (so `noise` may carry leading sample dimensions).
    pub fn sample(&self, noise: &Tensor) -> Sample {
        let u = &self.mean + self.log_std.exp() * noise;
        let log_prob = gaussian_log_prob_from_noise(noise, &self.log_std)
            - log1m_tanh_sq(&u).sum_dim_intlist(-1, false, tch::Kind::Float);
        Sample {
            action: u.tanh(),
            log_prob,
        }
    }

    /// The deterministic action used for evaluation: `tanh(mean)`.
    pub fn mode(&self) -> Tensor {
        self.mean.tanh()
    }

    /// Analytic `KL(self || other)` per state, summed over action dimensions.
    ///
    /// tanh is a bijection, so the KL between the squashed distributions equals the KL
    /// between the pre-tanh Gaussians (KL is invariant under invertible maps); eq. 7 uses it.
    pub fn kl(&self, other: &TanhGaussian) -> Tensor {
        let var_ratio = (&self.log_std - &other.log_std).exp().square();
        ((var_ratio + self.standardised_mean_gap_sq(other)) * 0.5 - 0.5 + &other.log_std
            - &self.log_std)
            .sum_dim_intlist(-1, false, tch::Kind::Float)
    }

    /// The term of [`Self::kl`] in the means alone, Σ_j ½ ((μ_j − μ'_j) / σ'_j)², per row.
    /// Its gradient in `self`'s mean equals the full KL's; it has none in `self`'s σ.
    pub fn kl_mean_term(&self, other: &TanhGaussian) -> Tensor {
        (self.standardised_mean_gap_sq(other) * 0.5).sum_dim_intlist(-1, false, tch::Kind::Float)
    }

    /// ((μ − μ') / σ')² per action dimension: the KL's mean term before its ½ and sum.
    fn standardised_mean_gap_sq(&self, other: &TanhGaussian) -> Tensor {
        ((&self.mean - &other.mean) * (-&other.log_std).exp()).square()
    }
}

#[cfg(test)]
mod tests {
    use rand_distr::{Distribution, StandardNormal};
    use tch::{Device, Kind};

    use super::*;
    use crate::rng::{normal, rng_for};

    fn t(values: &[f32]) -> Tensor {
        Tensor::from_slice(values)
    }

    #[test]
    fn log_std_bounds_are_smooth_and_respected() {
        let raw = t(&[-1e4, -1.0, 0.0, 1.0, 1e4]);
        let b: Vec<f32> = Vec::try_from(bound_log_std(&raw, -20.0, 2.0)).unwrap();
        assert_eq!(b[0], -20.0);
        assert_eq!(b[4], 2.0);
        assert!((b[2] - -9.0).abs() < 1e-5);
        assert!(b.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn log1m_tanh_sq_is_stable_and_exact() {
        let u = t(&[0.0, 0.5, -3.0, 20.0, -40.0]);
        let got: Vec<f32> = Vec::try_from(log1m_tanh_sq(&u)).unwrap();
        for (x, g) in [0.0f64, 0.5, -3.0, 20.0, -40.0].iter().zip(&got) {
            // 1 - tanh^2 = sech^2 = 4 / (e^x + e^-x)^2
            let exact = (4.0f64).ln() - 2.0 * (x.exp() + (-x).exp()).ln();
            assert!(
                (exact - *g as f64).abs() < 1e-4 * exact.abs().max(1.0),
                "{x}: {exact} vs {g}"
            );
        }
    }

    /// The tanh-Gaussian density, integrated over `[-1, 1]` numerically, is 1, and its
    /// histogram of samples matches it bin by bin (1-D change-of-variables check).
    #[test]
    fn tanh_gaussian_log_prob_is_the_density_of_the_samples() {
        let (mu, ls) = (0.4f32, -0.3f32);
        let dist = TanhGaussian {
            mean: t(&[mu]).view([1, 1]),
            log_std: t(&[ls]).view([1, 1]),
        };
        // Density at a grid of actions a: invert u = atanh(a), noise = (u - mu) / std.
        let n_grid = 4000;
        let grid: Vec<f32> = (0..n_grid)
            .map(|i| -1.0 + (i as f32 + 0.5) * 2.0 / n_grid as f32)
            .collect();
        let noise: Vec<f32> = grid.iter().map(|a| (a.atanh() - mu) / ls.exp()).collect();
        let noise = t(&noise).view([n_grid as i64, 1]);
        let lp: Vec<f32> = Vec::try_from(dist.sample(&noise).log_prob).unwrap();
        let integral: f64 = lp
            .iter()
            .map(|l| (*l as f64).exp() * 2.0 / n_grid as f64)
            .sum();
        assert!(
            (integral - 1.0).abs() < 2e-3,
            "density integrates to {integral}"
        );

        let mut rng = rng_for(1, 0);
        let n = 200_000;
        let s = dist.sample(&normal(&mut rng, &[n, 1], Device::Cpu));
        let actions: Vec<f32> = Vec::try_from(s.action.view([-1])).unwrap();
        let bins = 20;
        let mut hist = vec![0usize; bins];
        for a in &actions {
            hist[(((a + 1.0) / 2.0 * bins as f32) as usize).min(bins - 1)] += 1;
        }
        let per_bin = n_grid / bins;
        for (b, count) in hist.iter().enumerate() {
            let expected: f64 = lp[b * per_bin..(b + 1) * per_bin]
                .iter()
                .map(|l| (*l as f64).exp() * 2.0 / n_grid as f64)
                .sum();
            let observed = *count as f64 / n as f64;
            let sd = (expected * (1.0 - expected) / n as f64).sqrt();
            assert!(
                (observed - expected).abs() < 5.0 * sd + 1e-4,
                "bin {b}: {observed} vs {expected}"
            );
        }
    }

    #[test]
    fn analytic_kl_matches_monte_carlo() {
        let p = TanhGaussian {
            mean: t(&[0.3, -1.0, 0.0]).view([1, 3]),
            log_std: t(&[-0.5, 0.2, 0.0]).view([1, 3]),
        };
        let q = TanhGaussian {
            mean: t(&[-0.2, -0.5, 1.0]).view([1, 3]),
            log_std: t(&[0.1, -0.4, 0.3]).view([1, 3]),
        };
        let analytic = p.kl(&q).double_value(&[0]);
        // E_p[log p(u) - log q(u)] over pre-tanh samples u ~ p (the tanh terms cancel).
        let mut rng = rng_for(2, 0);
        let n = 400_000;
        let (pm, ps, qm, qs) = (
            [0.3, -1.0, 0.0],
            [-0.5, 0.2, 0.0],
            [-0.2, -0.5, 1.0],
            [0.1, -0.4, 0.3],
        );
        let mut sum = 0.0f64;
        let mut sum_sq = 0.0f64;
        for _ in 0..n {
            let mut d = 0.0f64;
            for i in 0..3 {
                let e: f64 = StandardNormal.sample(&mut rng);
                let u = pm[i] + f64::exp(ps[i]) * e;
                let lq = -0.5 * ((u - qm[i]) / f64::exp(qs[i])).powi(2) - qs[i];
                let lp = -0.5 * e * e - ps[i];
                d += lp - lq;
            }
            sum += d;
            sum_sq += d * d;
        }
        let mc = sum / n as f64;
        let se = ((sum_sq / n as f64 - mc * mc) / n as f64).sqrt();
        assert!(
            (analytic - mc).abs() < 4.0 * se,
            "analytic {analytic} vs Monte Carlo {mc} ± {se}"
        );
        // and it is zero against itself, with zero gradient there.
        let pm_t = t(&pm.map(|x| x as f32))
            .view([1, 3])
            .set_requires_grad(true);
        let same = TanhGaussian {
            mean: pm_t.shallow_clone(),
            log_std: t(&ps.map(|x| x as f32)).view([1, 3]),
        };
        let fixed = TanhGaussian {
            mean: pm_t.detach(),
            log_std: same.log_std.detach(),
        };
        let kl = same.kl(&fixed).sum(Kind::Float);
        assert!(kl.double_value(&[]).abs() < 1e-7);
        let g = Tensor::run_backward(&[kl], &[&pm_t], false, false);
        assert!(g[0].abs().max().double_value(&[]) < 1e-7);
    }

    #[test]
    fn kl_mean_term_has_the_full_kls_pull_on_the_mean_and_none_on_sigma() {
        let mean = t(&[0.3, -1.0, 0.0]).view([1, 3]).set_requires_grad(true);
        let log_std = t(&[-0.5, 0.2, 0.0]).view([1, 3]).set_requires_grad(true);
        let p = TanhGaussian {
            mean: mean.shallow_clone(),
            log_std: log_std.shallow_clone(),
        };
        let q = TanhGaussian {
            mean: t(&[-0.2, -0.5, 1.0]).view([1, 3]),
            log_std: t(&[0.1, -0.4, 0.3]).view([1, 3]),
        };
        let (qm, qs) = ([-0.2f64, -0.5, 1.0], [0.1f64, -0.4, 0.3]);
        let expected: f64 = [0.3f64, -1.0, 0.0]
            .iter()
            .zip(qm.iter().zip(&qs))
            .map(|(m, (mq, sq))| 0.5 * ((m - mq) / sq.exp()).powi(2))
            .sum();
        let term = p.kl_mean_term(&q).sum(Kind::Float);
        assert!((term.double_value(&[]) - expected).abs() < 1e-5);
        let g_term = Tensor::run_backward(&[&term], &[&mean, &log_std], false, true);
        let g_full = Tensor::run_backward(&[p.kl(&q).sum(Kind::Float)], &[&mean], false, false);
        assert!((&g_term[0] - &g_full[0]).abs().max().double_value(&[]) < 1e-6);
        // undefined (no path) or zero: σ gets no gradient from the mean term.
        assert!(!g_term[1].defined() || g_term[1].abs().max().double_value(&[]) == 0.0);
        // With equal σ the two forms are the same number.
        let same_sigma = TanhGaussian {
            mean: q.mean.shallow_clone(),
            log_std: p.log_std.detach(),
        };
        let (a, b) = (p.kl(&same_sigma), p.kl_mean_term(&same_sigma));
        assert!((a - b).abs().max().double_value(&[]) < 1e-6);
    }
}
