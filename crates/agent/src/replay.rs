//! The replay buffer D. Besides `(s, a, r, s', terminated, truncated)` each transition keeps
//! the source policies' pre-tanh mean and log-std at `s`, computed once when it is inserted
//! (paper, implementation details), so an update never runs the source networks.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Tensor};

use crate::error::{AgentError, Result};

/// One environment transition as the learner stores it.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    pub obs: Vec<f64>,
    pub action: Vec<f64>,
    pub reward: f64,
    pub next_obs: Vec<f64>,
    /// A terminal state: the target does not bootstrap from `next_obs`.
    pub terminated: bool,
    /// The time limit was hit: the target still bootstraps (not a terminal).
    pub truncated: bool,
    /// The sources' outputs at `obs`, `[n_sources * A]` each, source-major.
    pub source_mean: Vec<f32>,
    pub source_log_std: Vec<f32>,
}

/// A sampled minibatch on the learner's device.
#[derive(Debug)]
pub struct Batch {
    pub obs: Tensor,
    pub action: Tensor,
    pub reward: Tensor,
    pub next_obs: Tensor,
    pub terminated: Tensor,
    /// `[n_sources, B, A]`.
    pub source_mean: Tensor,
    pub source_log_std: Tensor,
}

/// Column name, per-row width.
pub(crate) type Columns<'a> = [(&'static str, &'a Vec<f32>, usize); 8];

/// A ring buffer of f32 columns; the oldest transitions are overwritten once full.
#[derive(Debug, Clone)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    sources: usize,
    len: usize,
    next: usize,
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<f32>,
    truncated: Vec<f32>,
    source_mean: Vec<f32>,
    source_log_std: Vec<f32>,
}

fn write(column: &mut Vec<f32>, row: usize, width: usize, values: impl Iterator<Item = f32>) {
    let start = row * width;
    if start == column.len() {
        column.extend(values);
    } else {
        for (dst, v) in column[start..start + width].iter_mut().zip(values) {
            *dst = v;
        }
    }
}

impl ReplayBuffer {
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize, sources: usize) -> Self {
        Self {
            capacity,
            obs_dim,
            act_dim,
            sources,
            len: 0,
            next: 0,
            obs: Vec::new(),
            action: Vec::new(),
            reward: Vec::new(),
            next_obs: Vec::new(),
            terminated: Vec::new(),
            truncated: Vec::new(),
            source_mean: Vec::new(),
            source_log_std: Vec::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Where the next transition goes (for checkpoints).
    pub fn cursor(&self) -> usize {
        self.next
    }

    pub fn push(&mut self, t: &Transition) -> Result<()> {
        let (d, a, sa) = (self.obs_dim, self.act_dim, self.sources * self.act_dim);
        let bad = |what: &str, got: usize, want: usize| {
            Err(AgentError::Invalid(format!(
                "transition {what} has {got} values, expected {want}"
            )))
        };
        if t.obs.len() != d {
            return bad("obs", t.obs.len(), d);
        }
        if t.next_obs.len() != d {
            return bad("next_obs", t.next_obs.len(), d);
        }
        if t.action.len() != a {
            return bad("action", t.action.len(), a);
        }
        if t.source_mean.len() != sa || t.source_log_std.len() != sa {
            return bad(
                "source outputs",
                t.source_mean.len().min(t.source_log_std.len()),
                sa,
            );
        }
        let row = self.next;
        write(&mut self.obs, row, d, t.obs.iter().map(|&x| x as f32));
        write(&mut self.action, row, a, t.action.iter().map(|&x| x as f32));
        write(&mut self.reward, row, 1, std::iter::once(t.reward as f32));
        write(
            &mut self.next_obs,
            row,
            d,
            t.next_obs.iter().map(|&x| x as f32),
        );
        write(
            &mut self.terminated,
            row,
            1,
            std::iter::once(t.terminated as u8 as f32),
        );
        write(
            &mut self.truncated,
            row,
            1,
            std::iter::once(t.truncated as u8 as f32),
        );
        write(
            &mut self.source_mean,
            row,
            sa,
            t.source_mean.iter().copied(),
        );
        write(
            &mut self.source_log_std,
            row,
            sa,
            t.source_log_std.iter().copied(),
        );
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        Ok(())
    }

    /// `n` transitions drawn uniformly with replacement.
    pub fn sample(&self, n: usize, rng: &mut ChaCha8Rng, device: Device) -> Batch {
        assert!(self.len > 0, "sampling from an empty replay buffer");
        let idx: Vec<usize> = (0..n).map(|_| rng.random_range(0..self.len)).collect();
        let gather = |col: &[f32], width: usize| -> Tensor {
            let mut out = Vec::with_capacity(n * width);
            for &i in &idx {
                out.extend_from_slice(&col[i * width..(i + 1) * width]);
            }
            Tensor::from_slice(&out)
                .view([n as i64, width as i64])
                .to_device(device)
        };
        let (ns, a) = (self.sources as i64, self.act_dim as i64);
        let per_source = |col: &[f32]| {
            gather(col, self.sources * self.act_dim)
                .view([n as i64, ns, a])
                .permute([1, 0, 2])
        };
        Batch {
            obs: gather(&self.obs, self.obs_dim),
            action: gather(&self.action, self.act_dim),
            reward: gather(&self.reward, 1).view([-1]),
            next_obs: gather(&self.next_obs, self.obs_dim),
            terminated: gather(&self.terminated, 1).view([-1]),
            source_mean: per_source(&self.source_mean),
            source_log_std: per_source(&self.source_log_std),
        }
    }

    /// The stored columns with their row widths (for checkpoints).
    pub(crate) fn columns(&self) -> Columns<'_> {
        let sa = self.sources * self.act_dim;
        [
            ("obs", &self.obs, self.obs_dim),
            ("action", &self.action, self.act_dim),
            ("reward", &self.reward, 1),
            ("next_obs", &self.next_obs, self.obs_dim),
            ("terminated", &self.terminated, 1),
            ("truncated", &self.truncated, 1),
            ("source_mean", &self.source_mean, sa),
            ("source_log_std", &self.source_log_std, sa),
        ]
    }

    /// Rebuilds the buffer from checkpointed columns; checks every width and length.
    pub(crate) fn restore(
        &mut self,
        len: usize,
        cursor: usize,
        mut column: impl FnMut(&str) -> Option<Vec<f32>>,
    ) -> Result<(), String> {
        if len > self.capacity || cursor >= self.capacity.max(1) {
            return Err(format!(
                "replay holds {len} transitions (cursor {cursor}) but capacity is {}",
                self.capacity
            ));
        }
        let widths: Vec<(&'static str, usize)> =
            self.columns().iter().map(|(n, _, w)| (*n, *w)).collect();
        let mut cols = Vec::new();
        for (name, width) in widths {
            let data = column(name).ok_or_else(|| format!("replay column `{name}` is missing"))?;
            if data.len() != len * width {
                return Err(format!(
                    "replay column `{name}` has {} values, expected {len} x {width}",
                    data.len()
                ));
            }
            cols.push(data);
        }
        let mut it = cols.into_iter();
        let mut next_col = || it.next().expect("eight columns");
        self.obs = next_col();
        self.action = next_col();
        self.reward = next_col();
        self.next_obs = next_col();
        self.terminated = next_col();
        self.truncated = next_col();
        self.source_mean = next_col();
        self.source_log_std = next_col();
        self.len = len;
        self.next = cursor;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::rng_for;

    fn transition(i: usize) -> Transition {
        Transition {
            obs: vec![i as f64, 0.0],
            action: vec![0.5],
            reward: -(i as f64),
            next_obs: vec![i as f64 + 1.0, 0.0],
            terminated: i.is_multiple_of(2),
            truncated: false,
            source_mean: vec![i as f32, 2.0 * i as f32],
            source_log_std: vec![-1.0, -2.0],
        }
    }

    #[test]
    fn ring_overwrites_the_oldest_and_rows_stay_aligned() {
        let mut r = ReplayBuffer::new(3, 2, 1, 2);
        for i in 0..5 {
            r.push(&transition(i)).unwrap();
        }
        assert_eq!(r.len(), 3);
        let b = r.sample(64, &mut rng_for(0, 0), Device::Cpu);
        let obs: Vec<f32> = Vec::try_from(b.obs.select(1, 0)).unwrap();
        let rew: Vec<f32> = Vec::try_from(&b.reward).unwrap();
        let term: Vec<f32> = Vec::try_from(&b.terminated).unwrap();
        let src: Vec<f32> = Vec::try_from(b.source_mean.select(0, 1).select(1, 0)).unwrap();
        for j in 0..64 {
            assert!(obs[j] >= 2.0, "old transitions were overwritten");
            assert_eq!(rew[j], -obs[j]);
            assert_eq!(
                term[j],
                if (obs[j] as usize).is_multiple_of(2) {
                    1.0
                } else {
                    0.0
                }
            );
            assert_eq!(src[j], 2.0 * obs[j]);
        }
        assert_eq!(b.source_mean.size(), vec![2, 64, 1]);
    }

    #[test]
    fn wrong_sizes_are_refused() {
        let mut r = ReplayBuffer::new(3, 2, 1, 2);
        let mut t = transition(0);
        t.source_mean.pop();
        assert!(
            r.push(&t)
                .unwrap_err()
                .to_string()
                .contains("source outputs")
        );
    }
}
