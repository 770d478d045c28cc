//! Adam on plain tensors (tch's `nn::Optimizer` hides its moments, which a checkpoint must
//! save). Same update as `torch.optim.Adam` with default betas and eps:
//! `m ← β1 m + (1-β1) g`, `v ← β2 v + (1-β2) g²`,
//! `p ← p - lr · (m / (1-β1^t)) / (sqrt(v / (1-β2^t)) + eps)`.

use tch::Tensor;

pub const BETA1: f64 = 0.9;
pub const BETA2: f64 = 0.999;
pub const EPS: f64 = 1e-8;

#[derive(Debug)]
pub struct Adam {
    pub lr: f64,
    pub step: u64,
    /// First and second moments, one per parameter, in parameter order.
    pub m: Vec<Tensor>,
    pub v: Vec<Tensor>,
}

impl Adam {
    pub fn new(params: &[&Tensor], lr: f64) -> Self {
        Self {
            lr,
            step: 0,
            m: params.iter().map(|p| p.zeros_like()).collect(),
            v: params.iter().map(|p| p.zeros_like()).collect(),
        }
    }

    /// One step on `params` with their gradients `grads` (same order as at construction).
    pub fn step(&mut self, params: &mut [&mut Tensor], grads: &[Tensor]) {
        assert_eq!(params.len(), grads.len(), "one gradient per parameter");
        assert_eq!(
            params.len(),
            self.m.len(),
            "the parameters this optimiser was built for"
        );
        self.step += 1;
        let t = self.step as i32;
        let bias1 = 1.0 - BETA1.powi(t);
        let bias2_sqrt = (1.0 - BETA2.powi(t)).sqrt();
        tch::no_grad(|| {
            for ((p, g), (m, v)) in params
                .iter_mut()
                .zip(grads)
                .zip(self.m.iter_mut().zip(self.v.iter_mut()))
            {
                let _ = m.lerp_(g, 1.0 - BETA1);
                let _ = v.g_mul_scalar_(BETA2);
                let _ = v.addcmul_(&(g * (1.0 - BETA2)), g);
                let denom = (v.sqrt() / bias2_sqrt) + EPS;
                let _ = p.addcdiv_(&(&*m * (-self.lr / bias1)), &denom);
            }
        });
    }

    pub fn moments(&self) -> impl Iterator<Item = (&Tensor, &Tensor)> {
        self.m.iter().zip(self.v.iter())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three steps on f(p) = sum(p^2) from p = [1, -2] with lr 0.1 follow the formula, and
    /// land where torch.optim.Adam(lr=0.1) does (values printed by PyTorch 2.13).
    #[test]
    fn matches_the_torch_update_rule() {
        let mut p = Tensor::from_slice(&[1.0f32, -2.0]).set_requires_grad(true);
        let mut adam = Adam::new(&[&p], 0.1);
        let mut expected = [1.0f64, -2.0];
        let (mut m, mut v) = ([0.0f64; 2], [0.0f64; 2]);
        for t in 1..=3 {
            let g = &p * 2.0;
            let gv: Vec<f32> = Vec::try_from(g.detach()).unwrap();
            adam.step(&mut [&mut p], &[g.detach()]);
            for i in 0..2 {
                let gi = gv[i] as f64;
                m[i] = BETA1 * m[i] + (1.0 - BETA1) * gi;
                v[i] = BETA2 * v[i] + (1.0 - BETA2) * gi * gi;
                let mh = m[i] / (1.0 - BETA1.powi(t));
                let vh = v[i] / (1.0 - BETA2.powi(t));
                expected[i] -= 0.1 * mh / (vh.sqrt() + EPS);
            }
        }
        let got: Vec<f32> = Vec::try_from(p.detach()).unwrap();
        for i in 0..2 {
            assert!(
                (got[i] as f64 - expected[i]).abs() < 1e-5,
                "{got:?} vs {expected:?}"
            );
        }
        assert!(
            (got[0] - 0.701_586_3).abs() < 1e-6 && (got[1] + 1.700_623_4).abs() < 1e-6,
            "{got:?}"
        );
    }
}
