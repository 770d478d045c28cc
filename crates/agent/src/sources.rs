//! Source policies π_1..π_n (section 3, problem formulation). Each one maps a batch of
//! observations to the pre-tanh mean and log-std of a tanh-Gaussian, the form every
//! candidate of eq. 6 takes and the form the replay buffer caches.

use std::path::Path;

use iob_config::SourceConfig;
use tch::{Device, Tensor};

use crate::checkpoint;
use crate::error::{AgentError, Result};
use crate::host::to_vec;
use crate::nets::Actor;

/// Pre-tanh `mean` and `log_std`, `[batch * A]` row-major each.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceOutput {
    pub mean: Vec<f32>,
    pub log_std: Vec<f32>,
}

/// A fixed policy reused for transfer.
pub trait SourcePolicy: Send {
    /// A short name for logs and the guidance-selection figures (Figure 5).
    fn name(&self) -> &str;
    fn obs_dim(&self) -> usize;
    fn action_dim(&self) -> usize;
    /// `obs` holds `batch` observations, row-major.
    fn gaussian(&self, obs: &[f32], batch: usize) -> Result<SourceOutput>;
}

/// A deterministic controller, e.g. a Meta-World scripted policy.
pub type ScriptedFn = Box<dyn Fn(&[f64]) -> Vec<f64> + Send>;

/// A deterministic action `a = f(s)` wrapped as the Gaussian `N(atanh(clip(a, ±c)), σ)`
/// over pre-tanh actions, so that `tanh` of its mean is `a` (up to the clip).
pub struct ScriptedSource {
    name: String,
    act_dim: usize,
    obs_dim: usize,
    log_sigma: f32,
    clip: f64,
    policy: ScriptedFn,
}

impl ScriptedSource {
    pub fn new(
        name: impl Into<String>,
        obs_dim: usize,
        act_dim: usize,
        sigma: f64,
        clip: f64,
        policy: ScriptedFn,
    ) -> Result<Self> {
        let name = name.into();
        if !(sigma.is_finite() && sigma > 0.0 && clip > 0.0 && clip < 1.0) {
            return Err(AgentError::Source {
                name,
                message: format!(
                    "needs sigma > 0 and clip in (0, 1), got sigma {sigma}, clip {clip}"
                ),
            });
        }
        Ok(Self {
            name,
            act_dim,
            obs_dim,
            log_sigma: sigma.ln() as f32,
            clip,
            policy,
        })
    }
}

impl SourcePolicy for ScriptedSource {
    fn name(&self) -> &str {
        &self.name
    }
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn action_dim(&self) -> usize {
        self.act_dim
    }
    fn gaussian(&self, obs: &[f32], batch: usize) -> Result<SourceOutput> {
        check_obs(&self.name, obs, batch, self.obs_dim)?;
        let mut mean = Vec::with_capacity(batch * self.act_dim);
        for row in obs.chunks(self.obs_dim) {
            let s: Vec<f64> = row.iter().map(|&x| x as f64).collect();
            let a = (self.policy)(&s);
            if a.len() != self.act_dim {
                return Err(AgentError::Source {
                    name: self.name.clone(),
                    message: format!(
                        "returned {} action values, the task has {}",
                        a.len(),
                        self.act_dim
                    ),
                });
            }
            mean.extend(
                a.iter()
                    .map(|&x| x.clamp(-self.clip, self.clip).atanh() as f32),
            );
        }
        Ok(SourceOutput {
            log_std: vec![self.log_sigma; mean.len()],
            mean,
        })
    }
}

/// The uniformly random policy of the random-source ablation (section 5.4.2).
///
/// A uniform action `a ~ U[-1, 1]` has pre-tanh `u = atanh(a)` with density `sech²(u) / 2`,
/// a logistic distribution of scale 1/2 and variance π²/12. The Gaussian closest to it in
/// `KL(p_u || N)` matches its mean and variance: `N(0, σ²)` with `σ = π / sqrt(12) ≈ 0.907`,
/// independent of the state. After tanh its density is within ±25% of the uniform 1/2 on
/// `[-0.98, 0.98]` (0.44 at 0, 0.62 at ±0.9) and falls off only in the last 2% near ±1.
pub struct RandomSource {
    act_dim: usize,
    obs_dim: usize,
}

impl RandomSource {
    pub const LOG_STD: f32 = -0.097_723_44; // ln(π / sqrt(12))

    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self { act_dim, obs_dim }
    }
}

impl SourcePolicy for RandomSource {
    fn name(&self) -> &str {
        "random"
    }
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn action_dim(&self) -> usize {
        self.act_dim
    }
    fn gaussian(&self, obs: &[f32], batch: usize) -> Result<SourceOutput> {
        check_obs("random", obs, batch, self.obs_dim)?;
        let n = batch * self.act_dim;
        Ok(SourceOutput {
            mean: vec![0.0; n],
            log_std: vec![Self::LOG_STD; n],
        })
    }
}

/// An actor exported by this project (`Agent::export_actor`), e.g. trained on another task.
pub struct ActorSource {
    name: String,
    obs_dim: usize,
    actor: Actor,
    device: Device,
}

impl ActorSource {
    /// Loads an exported actor; refuses it unless its observation and action sizes match.
    pub fn load(path: &Path, obs_dim: usize, act_dim: usize, device: Device) -> Result<Self> {
        let actor = checkpoint::load_actor(path, obs_dim, act_dim, device)?;
        let name = source_name(path);
        Ok(Self {
            name,
            obs_dim,
            actor,
            device,
        })
    }
}

/// A checkpoint source's name: its file's stem, or, for the `actor.safetensors` that every
/// run folder exports, the run folder's name (`00-reach-v3/actor.safetensors` → `00-reach-v3`).
fn source_name(path: &Path) -> String {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned());
    let folder = path
        .parent()
        .and_then(Path::file_name)
        .map(|s| s.to_string_lossy().into_owned());
    match (stem, folder) {
        (Some(stem), Some(folder)) if stem == "actor" => folder,
        (Some(stem), _) => stem,
        (None, _) => "actor".into(),
    }
}

impl SourcePolicy for ActorSource {
    fn name(&self) -> &str {
        &self.name
    }
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn action_dim(&self) -> usize {
        self.actor.act_dim
    }
    fn gaussian(&self, obs: &[f32], batch: usize) -> Result<SourceOutput> {
        check_obs(&self.name, obs, batch, self.obs_dim)?;
        let x = Tensor::from_slice(obs)
            .view([batch as i64, self.obs_dim as i64])
            .to_device(self.device);
        let d = tch::no_grad(|| self.actor.forward(&x));
        Ok(SourceOutput {
            mean: to_vec(&d.mean)?,
            log_std: to_vec(&d.log_std)?,
        })
    }
}

/// A source policy of a continual sequence: the policy of task `task`, which sees its own
/// one-hot task id at the end of each observation instead of the current task's.
pub struct TaskIdSource {
    inner: Box<dyn SourcePolicy>,
    task: usize,
    tasks: usize,
}

impl TaskIdSource {
    /// Refuses a task outside the sequence, or a source whose observations cannot end with
    /// a `tasks`-wide task id.
    pub fn new(inner: Box<dyn SourcePolicy>, task: usize, tasks: usize) -> Result<Self> {
        if task >= tasks || inner.obs_dim() < tasks {
            return Err(AgentError::Source {
                name: inner.name().to_owned(),
                message: format!(
                    "cannot see task {task} of {tasks} in observations of size {}",
                    inner.obs_dim()
                ),
            });
        }
        Ok(Self { inner, task, tasks })
    }
}

impl SourcePolicy for TaskIdSource {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn obs_dim(&self) -> usize {
        self.inner.obs_dim()
    }
    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }
    fn gaussian(&self, obs: &[f32], batch: usize) -> Result<SourceOutput> {
        let d = self.inner.obs_dim();
        check_obs(self.inner.name(), obs, batch, d)?;
        let mut own = obs.to_vec();
        for row in own.chunks_exact_mut(d) {
            for (j, v) in row[d - self.tasks..].iter_mut().enumerate() {
                *v = f32::from(u8::from(j == self.task));
            }
        }
        self.inner.gaussian(&own, batch)
    }
}

fn check_obs(name: &str, obs: &[f32], batch: usize, obs_dim: usize) -> Result<()> {
    if obs.len() != batch * obs_dim {
        return Err(AgentError::Source {
            name: name.to_owned(),
            message: format!(
                "got {} observation values for {batch} states of size {obs_dim}",
                obs.len()
            ),
        });
    }
    Ok(())
}

/// Builds the configured sources. `scripted` resolves a task name to its scripted controller
/// (the Meta-World crate provides them; this crate does not depend on it).
pub fn build_sources(
    configs: &[SourceConfig],
    obs_dim: usize,
    act_dim: usize,
    device: Device,
    scripted: &mut dyn FnMut(&str) -> Option<ScriptedFn>,
) -> Result<Vec<Box<dyn SourcePolicy>>> {
    configs
        .iter()
        .map(|c| -> Result<Box<dyn SourcePolicy>> {
            Ok(match c {
                SourceConfig::Scripted { task, sigma, clip } => {
                    let policy = scripted(task).ok_or_else(|| AgentError::Source {
                        name: task.clone(),
                        message: "no scripted policy is known for this task".into(),
                    })?;
                    Box::new(ScriptedSource::new(
                        task.clone(),
                        obs_dim,
                        act_dim,
                        *sigma,
                        *clip,
                        policy,
                    )?)
                }
                SourceConfig::Checkpoint { path } => {
                    Box::new(ActorSource::load(path, obs_dim, act_dim, device)?)
                }
                SourceConfig::Random => Box::new(RandomSource::new(obs_dim, act_dim)),
            })
        })
        .collect()
}

/// Per-state rows of the sources' means and log-stds.
pub type SourceRows = (Vec<Vec<f32>>, Vec<Vec<f32>>);

/// All sources at a batch of states, as `([B][n * A], [B][n * A])` source-major rows (the
/// layout of [`crate::Transition`]'s cached outputs).
pub fn query_sources(
    sources: &[Box<dyn SourcePolicy>],
    obs: &[f32],
    batch: usize,
) -> Result<SourceRows> {
    let mut mean = vec![Vec::new(); batch];
    let mut log_std = vec![Vec::new(); batch];
    for s in sources {
        let out = s.gaussian(obs, batch)?;
        let a = s.action_dim();
        for b in 0..batch {
            mean[b].extend_from_slice(&out.mean[b * a..(b + 1) * a]);
            log_std[b].extend_from_slice(&out.log_std[b * a..(b + 1) * a]);
        }
    }
    Ok((mean, log_std))
}

/// Refuses the first source whose observation or action size is not the task's.
pub(crate) fn check_source_shapes(
    sources: &[Box<dyn SourcePolicy>],
    obs_dim: usize,
    act_dim: usize,
) -> Result<()> {
    if let Some(s) = sources
        .iter()
        .find(|s| s.action_dim() != act_dim || s.obs_dim() != obs_dim)
    {
        return Err(AgentError::Source {
            name: s.name().to_owned(),
            message: format!(
                "takes observations of size {} and acts in {} dimensions, the task has {obs_dim} and {act_dim}",
                s.obs_dim(),
                s.action_dim()
            ),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checkpoint_sources_are_named_by_file_or_by_run_folder() {
        let name = |p: &str| source_name(Path::new(p));
        assert_eq!(name("sources/push-v3.safetensors"), "push-v3");
        assert_eq!(
            name("results/c/seed-1/00-reach-v3/actor.safetensors"),
            "00-reach-v3"
        );
        assert_eq!(name("actor.safetensors"), "actor");
    }

    #[test]
    fn scripted_actions_are_the_tanh_of_the_mean() {
        let s = ScriptedSource::new(
            "half",
            2,
            2,
            0.3,
            0.99,
            Box::new(|o: &[f64]| vec![o[0] / 2.0, 5.0]),
        )
        .unwrap();
        let out = s.gaussian(&[0.8, 0.0, -0.4, 0.0], 2).unwrap();
        assert!((out.mean[0].tanh() - 0.4).abs() < 1e-6);
        assert!((out.mean[1].tanh() - 0.99).abs() < 1e-6, "clipped to ±c");
        assert!((out.mean[2].tanh() + 0.2).abs() < 1e-6);
        assert!(out.log_std.iter().all(|&l| (l - 0.3f32.ln()).abs() < 1e-6));
        assert!(s.gaussian(&[0.0; 3], 2).is_err());
        // atanh(±1) is infinite, and a Gaussian needs σ > 0: refused, NaN included.
        let make = |sigma: f64, clip: f64| {
            ScriptedSource::new("x", 2, 2, sigma, clip, Box::new(|_: &[f64]| vec![0.0; 2]))
        };
        for (sigma, clip) in [(0.3, 1.0), (0.3, f64::NAN), (0.0, 0.9), (f64::NAN, 0.9)] {
            let err = make(sigma, clip).err().expect("refused").to_string();
            assert!(err.contains("sigma") && err.contains("clip"), "{err}");
        }
    }

    #[test]
    fn random_source_is_nearly_uniform_after_tanh() {
        assert!(
            (RandomSource::LOG_STD as f64 - (std::f64::consts::PI / 12f64.sqrt()).ln()).abs()
                < 1e-6
        );
        // Density of tanh(u), u ~ N(0, σ²), at a in [-0.95, 0.95]: stays near 1/2.
        let sigma = (RandomSource::LOG_STD as f64).exp();
        for i in -49..=49 {
            let a = i as f64 * 0.02;
            let u = a.atanh();
            let density = (-(u * u) / (2.0 * sigma * sigma)).exp()
                / (sigma * (2.0 * std::f64::consts::PI).sqrt())
                / (1.0 - a * a);
            assert!(
                (density - 0.5).abs() < 0.5 * 0.25,
                "density {density} at {a}"
            );
        }
    }
}
