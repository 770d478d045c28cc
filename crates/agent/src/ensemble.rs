//! The critic ensemble `{Q_θk | k = 1..K}` (section 4.1): K independently initialised
//! Q-networks stored as stacked weights `[K, in, out]`, so all members run in one batched
//! matmul (`baddbmm`) instead of K calls. `Q_{π_tar}(s, a) = min_k Q_θk(s, a)` (eq. 8).
//!
//! The first layer is split into a state part and an action part,
//! `W_1 [s; a] + b = (W_s s + b) + W_a a`, so that when many actions are scored at the
//! same state (eq. 6, target values) the state part is computed once per state.

use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

use crate::rng::uniform;

/// One member's initial `(w_state, w_action, b_first, layers)` before stacking.
type Member = (Tensor, Tensor, Tensor, Vec<(Tensor, Tensor)>);

#[derive(Debug)]
pub struct Ensemble {
    pub members: usize,
    /// State part of the first layer `[K, D, H1]`.
    w_state: Tensor,
    /// Action part of the first layer `[K, A, H1]`.
    w_action: Tensor,
    /// First-layer bias `[K, 1, H1]`.
    b_first: Tensor,
    /// Remaining layers `(weight [K, in, out], bias [K, 1, out])`; the last has `out = 1`.
    layers: Vec<(Tensor, Tensor)>,
}

impl Ensemble {
    /// K members, each initialised from its own draws (PyTorch's default `Linear` init with
    /// fan-in `D + A` for the first layer), so members start different.
    pub fn new(
        members: usize,
        obs_dim: usize,
        act_dim: usize,
        hidden: &[usize],
        rng: &mut ChaCha8Rng,
        device: Device,
    ) -> Self {
        let k = members as i64;
        let (d, a) = (obs_dim as i64, act_dim as i64);
        let sizes: Vec<i64> = hidden.iter().map(|&h| h as i64).chain([1]).collect();
        let mut per_member = Vec::with_capacity(members);
        for _ in 0..members {
            let bound = 1.0 / ((d + a) as f64).sqrt();
            let ws = uniform(rng, &[d, sizes[0]], bound, device);
            let wa = uniform(rng, &[a, sizes[0]], bound, device);
            let b = uniform(rng, &[1, sizes[0]], bound, device);
            let rest: Vec<(Tensor, Tensor)> = sizes
                .windows(2)
                .map(|w| {
                    let bound = 1.0 / (w[0] as f64).sqrt();
                    (
                        uniform(rng, &[w[0], w[1]], bound, device),
                        uniform(rng, &[1, w[1]], bound, device),
                    )
                })
                .collect();
            per_member.push((ws, wa, b, rest));
        }
        let stack = |f: &dyn Fn(&Member) -> &Tensor| {
            Tensor::stack(&per_member.iter().map(f).collect::<Vec<_>>(), 0).set_requires_grad(true)
        };
        let w_state = stack(&|m| &m.0);
        let w_action = stack(&|m| &m.1);
        let b_first = stack(&|m| &m.2);
        let layers = (0..sizes.len() - 1)
            .map(|l| (stack(&|m| &m.3[l].0), stack(&|m| &m.3[l].1)))
            .collect();
        debug_assert_eq!(w_state.size()[0], k);
        Self {
            members,
            w_state,
            w_action,
            b_first,
            layers,
        }
    }

    /// Parameters in a fixed order with names `prefix.*`.
    pub fn named_params(&self, prefix: &str) -> Vec<(String, &Tensor)> {
        let mut out = vec![
            (format!("{prefix}.first.w_state"), &self.w_state),
            (format!("{prefix}.first.w_action"), &self.w_action),
            (format!("{prefix}.first.bias"), &self.b_first),
        ];
        for (i, (w, b)) in self.layers.iter().enumerate() {
            out.push((format!("{prefix}.{}.weight", i + 1), w));
            out.push((format!("{prefix}.{}.bias", i + 1), b));
        }
        out
    }

    pub fn params(&self) -> Vec<&Tensor> {
        self.named_params("q").into_iter().map(|(_, t)| t).collect()
    }

    fn map(&self, f: impl Fn(&Tensor) -> Tensor) -> Self {
        Self {
            members: self.members,
            w_state: f(&self.w_state),
            w_action: f(&self.w_action),
            b_first: f(&self.b_first),
            layers: self.layers.iter().map(|(w, b)| (f(w), f(b))).collect(),
        }
    }

    /// A frozen copy sharing storage: gradients flow to the inputs (actions) only, which is
    /// what the actor loss needs, and no weight gradients are computed for nothing.
    pub fn detached(&self) -> Self {
        self.map(Tensor::detach)
    }

    /// A no-grad copy in another precision (bf16 guidance scoring).
    pub fn to_kind(&self, kind: Kind) -> Self {
        self.map(|t| t.detach().to_kind(kind))
    }

    /// An independent deep copy (target networks start equal to the critics, Algorithm 2 line 3).
    pub fn deep_copy(&self) -> Self {
        self.map(|t| t.detach().copy())
    }

    /// Polyak averaging `θ̄ ← τ θ + (1 - τ) θ̄` (Algorithm 2 line 14), in place.
    pub fn polyak_from(&mut self, online: &Ensemble, tau: f64) {
        tch::no_grad(|| {
            for (target, source) in self.params_mut().into_iter().zip(online.params()) {
                let _ = target.lerp_(source, tau);
            }
        });
    }

    /// [`Self::named_params`], mutable: what a checkpoint loads into.
    pub(crate) fn named_params_mut(&mut self, prefix: &str) -> Vec<(String, &mut Tensor)> {
        let names: Vec<String> = self
            .named_params(prefix)
            .into_iter()
            .map(|(n, _)| n)
            .collect();
        names.into_iter().zip(self.params_mut()).collect()
    }

    pub(crate) fn params_mut(&mut self) -> Vec<&mut Tensor> {
        let mut out = vec![&mut self.w_state, &mut self.w_action, &mut self.b_first];
        for (w, b) in self.layers.iter_mut() {
            out.push(w);
            out.push(b);
        }
        out
    }

    fn tail(&self, mut h: Tensor) -> Tensor {
        let last = self.layers.len() - 1;
        for (i, (w, b)) in self.layers.iter().enumerate() {
            h = b.baddbmm(&h, w, 1.0, 1.0);
            if i < last {
                h = h.relu_();
            }
        }
        h
    }

    /// Each member on its own data: `obs [K, B, D]`, `act [K, B, A]` -> `Q [K, B]`
    /// (critic training on K minibatches, Algorithm 2 line 13).
    pub fn forward_each(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        let mut h = self.b_first.baddbmm(obs, &self.w_state, 1.0, 1.0).baddbmm(
            act,
            &self.w_action,
            1.0,
            1.0,
        );
        self.tail(h.relu_()).squeeze_dim(-1)
    }

    /// The state part of the first layer for every member: `obs [B, D] -> [K, B, H1]`.
    pub fn state_part(&self, obs: &Tensor) -> Tensor {
        let k = self.members as i64;
        let obs = obs.to_kind(self.w_state.kind());
        let (b, d) = (obs.size()[0], obs.size()[1]);
        self.b_first.baddbmm(
            &obs.unsqueeze(0).expand([k, b, d], false),
            &self.w_state,
            1.0,
            1.0,
        )
    }

    /// All members on `G` actions at each of `B` states: `state_part [K, B, H1]`,
    /// `act [G, B, A]` -> `Q [K, G, B]`, with the state part added by broadcasting.
    pub fn forward_shared(&self, state_part: &Tensor, act: &Tensor) -> Tensor {
        let (k, b, h1) = {
            let s = state_part.size();
            (s[0], s[1], s[2])
        };
        let (g, a) = (act.size()[0], act.size()[2]);
        let act = act
            .to_kind(self.w_action.kind())
            .reshape([1, g * b, a])
            .expand([k, g * b, a], false);
        let mut h = act.bmm(&self.w_action).view([k, g, b, h1]);
        let _ = h.g_add_(&state_part.unsqueeze(1));
        let h = h.relu_().view([k, g * b, h1]);
        self.tail(h).view([k, g, b])
    }
}

impl Ensemble {
    /// `min_k Q_θk` for `G` actions at each of `B` states, without gradients: the same
    /// arithmetic as [`Ensemble::forward_shared`] followed by the min over members (eq. 8),
    /// run in chunks of about `rows` state-action pairs so that the activations stay in
    /// cache instead of streaming hundreds of megabytes through memory. Returns `[G, B]` f32.
    pub fn min_q_chunked(&self, state_part: &Tensor, act: &Tensor, rows: i64) -> Tensor {
        tch::no_grad(|| {
            let (g, b) = (act.size()[0], act.size()[1]);
            let out = Tensor::empty([g, b], (Kind::Float, act.device()));
            let rows = rows.max(1);
            if b >= rows {
                for gi in 0..g {
                    let mut b0 = 0;
                    while b0 < b {
                        let bn = rows.min(b - b0);
                        let q = self.forward_shared(
                            &state_part.narrow(1, b0, bn),
                            &act.narrow(0, gi, 1).narrow(1, b0, bn),
                        );
                        out.narrow(0, gi, 1)
                            .narrow(1, b0, bn)
                            .copy_(&q.amin(0, false).to_kind(Kind::Float));
                        b0 += bn;
                    }
                }
            } else {
                let per = (rows / b).max(1);
                let mut g0 = 0;
                while g0 < g {
                    let gn = per.min(g - g0);
                    let q = self.forward_shared(state_part, &act.narrow(0, g0, gn));
                    out.narrow(0, g0, gn)
                        .copy_(&q.amin(0, false).to_kind(Kind::Float));
                    g0 += gn;
                }
            }
            out
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::rng_for;

    #[test]
    fn shared_and_each_forwards_agree() {
        let mut rng = rng_for(3, 0);
        let q = Ensemble::new(3, 5, 2, &[16, 8], &mut rng, Device::Cpu);
        let obs = crate::rng::normal(&mut rng, &[4, 5], Device::Cpu);
        let act = crate::rng::normal(&mut rng, &[2, 4, 2], Device::Cpu);
        let shared = tch::no_grad(|| q.forward_shared(&q.state_part(&obs), &act));
        for g in 0..2 {
            let each = tch::no_grad(|| {
                q.forward_each(
                    &obs.unsqueeze(0).expand([3, 4, 5], false),
                    &act.get(g).unsqueeze(0).expand([3, 4, 2], false),
                )
            });
            let diff = (shared.select(1, g) - each).abs().max().double_value(&[]);
            assert!(diff < 1e-5, "{diff}");
        }
    }
}
