//! The state dict of a full checkpoint: which of [`Agent`]'s tensors and counters it holds,
//! what of the [`ReplayBuffer`] beside it (always its count of inserted transitions,
//! saved as the manifest's `env_steps`; its rows when asked, as `replay.*` tensors) and of
//! the [`Behavior`] that acts for it (its sources' names and its act RNG stream, the
//! manifest's `sources` and `act_rng`).
//! The layout is that of format version 1 ([`FORMAT_VERSION`]), which existing run folders
//! hold: changing what goes in here means a new format version. A MULTIPOLAR checkpoint
//! (which no earlier build can read: its config names the algorithm) has one tensor more,
//! its aggregation weights `actor.aggregation` among the actor's, with their Adam moments.
//! A MAMBA checkpoint (likewise new) adds the value networks V^k of its sources
//! (`mamba.value.{k}.*`), their Adam states (`adam.mamba.{k}.*`, steps in the manifest's
//! `mamba`) and, with the replay rows, their Monte-Carlo samples (`mamba.samples.{k}.*`).

use std::collections::HashMap;
use std::path::Path;

use iob_config::AgentConfig;
use rand_chacha::ChaCha8Rng;

use super::Agent;
use crate::behavior::Behavior;
use crate::checkpoint::Loaded;
use crate::checkpoint::{
    CHECKPOINT_FORMAT, FORMAT_VERSION, MambaManifest, Manifest, Owned, StateManifest,
    actor_tensors, adam_named, adam_tensors, export_actor_file, f32_bytes, named_mut_actor, owned,
    read_file, write_file,
};
use crate::error::{AgentError, Result};
use crate::packnet::PackNet;
use crate::replay::ReplayBuffer;
use crate::rng::RngState;

fn architecture(cfg: &AgentConfig) -> (Vec<usize>, Vec<usize>, usize) {
    (
        cfg.actor_hidden.clone(),
        cfg.critic_hidden.clone(),
        cfg.critics,
    )
}

impl Agent {
    /// Writes a full checkpoint of this agent, the env step count of `replay` (the
    /// transitions it has taken in) and the act stream of `behavior` (with its sources'
    /// names); `include_replay` also stores `replay`'s rows, which makes the resumed run
    /// continue exactly.
    pub fn save_checkpoint(
        &self,
        path: &Path,
        replay: &ReplayBuffer,
        behavior: &Behavior,
        include_replay: bool,
    ) -> Result<()> {
        self.check_replay(replay)?;
        behavior.check_agent(self)?;
        let mut tensors = actor_tensors(&self.actor)?;
        for (n, t) in self
            .critics
            .named_params("critic")
            .into_iter()
            .chain(self.targets.named_params("target"))
        {
            tensors.push((n, owned(t)?));
        }
        tensors.push(("log_alpha".into(), owned(&self.log_alpha)?));
        if let Some(h) = &self.haar {
            for (n, t) in h.named_state() {
                tensors.push((n, owned(t)?));
            }
            adam_tensors("haar.adam.policy", &h.policy_opt, &mut tensors)?;
            adam_tensors("haar.adam.critic", &h.critic_opt, &mut tensors)?;
            adam_tensors("haar.adam.alpha", &h.alpha_opt, &mut tensors)?;
        }
        adam_tensors("adam.actor", &self.actor_opt, &mut tensors)?;
        adam_tensors("adam.critic", &self.critic_opt, &mut tensors)?;
        adam_tensors("adam.alpha", &self.alpha_opt, &mut tensors)?;
        if let Some(packnet) = &self.packnet {
            for (i, o) in packnet.owners().enumerate() {
                tensors.push((owner_name(i), owned(&o.to_kind(tch::Kind::Float))?));
            }
        }
        let replay_rows = if include_replay {
            for (name, col, width) in replay.columns() {
                let rows = col.len() / width.max(1);
                tensors.push((
                    format!("replay.{name}"),
                    Owned {
                        shape: vec![rows, width],
                        bytes: f32_bytes(col),
                    },
                ));
            }
            Some((replay.len(), replay.cursor()))
        } else {
            None
        };
        let mamba = match &self.values {
            Some(values) => {
                for (n, t) in values.named_params() {
                    tensors.push((n, owned(t)?));
                }
                for (k, opt) in values.opts().iter().enumerate() {
                    adam_tensors(&format!("adam.mamba.{k}"), opt, &mut tensors)?;
                }
                let samples = include_replay.then(|| {
                    let d = values.obs_dim();
                    values
                        .rings
                        .iter()
                        .enumerate()
                        .map(|(k, r)| {
                            tensors.push((
                                format!("mamba.samples.{k}.obs"),
                                Owned {
                                    shape: vec![r.len, d],
                                    bytes: f32_bytes(&r.obs),
                                },
                            ));
                            tensors.push((
                                format!("mamba.samples.{k}.ret"),
                                Owned {
                                    shape: vec![r.len],
                                    bytes: f32_bytes(&r.ret),
                                },
                            ));
                            (r.len, r.cursor)
                        })
                        .collect()
                });
                Some(MambaManifest {
                    adam_steps: values.opts().iter().map(|o| o.step).collect(),
                    samples,
                })
            }
            None => None,
        };
        let manifest = Manifest {
            format: CHECKPOINT_FORMAT.into(),
            format_version: FORMAT_VERSION,
            crate_version: env!("CARGO_PKG_VERSION").into(),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            config: self.cfg.clone(),
            state: Some(StateManifest {
                seed: self.seed,
                sources: behavior.source_names(),
                updates: self.updates,
                env_steps: replay.inserted(),
                adam_steps: [
                    self.actor_opt.step,
                    self.critic_opt.step,
                    self.alpha_opt.step,
                ],
                update_rng: RngState::of(self.update_rng()),
                act_rng: RngState::of(behavior.rng()),
                replay: replay_rows,
                haar_adam_steps: self
                    .haar
                    .as_ref()
                    .map(|h| h.adam_steps())
                    .unwrap_or_default(),
                mamba,
                packnet: self.packnet.as_ref().map(PackNet::state),
            }),
        };
        write_file(path, &tensors, &manifest)
    }

    /// Restores a full checkpoint into this agent (built with the same config, sizes and
    /// number of sources), `replay` (its count of inserted transitions always, its rows when
    /// the checkpoint has them; otherwise it keeps what it holds) and `behavior` (its act
    /// stream). Nothing is changed unless everything matches.
    pub fn load_checkpoint(
        &mut self,
        path: &Path,
        replay: &mut ReplayBuffer,
        behavior: &mut Behavior,
    ) -> Result<()> {
        self.check_replay(replay)?;
        behavior.check_agent(self)?;
        let f = read_file(path, CHECKPOINT_FORMAT)?;
        if f.manifest.format != CHECKPOINT_FORMAT {
            return Err(f.mismatch(format!(
                "it is an `{}` file, not a full checkpoint",
                f.manifest.format
            )));
        }
        f.check_dims(self.obs_dim, self.act_dim)?;
        if architecture(&f.manifest.config) != architecture(&self.cfg) {
            let (a, c, k) = architecture(&f.manifest.config);
            return Err(f.mismatch(format!(
                "it has actor {a:?}, critics {c:?} x {k}; this agent has actor {:?}, critics {:?} x {}",
                self.cfg.actor_hidden, self.cfg.critic_hidden, self.cfg.critics
            )));
        }
        let state = f
            .manifest
            .state
            .clone()
            .ok_or_else(|| f.mismatch("it has no training state".into()))?;
        if state.sources.len() != self.sources {
            return Err(f.mismatch(format!(
                "it was trained with {} source policies ({:?}), this agent has {} ({:?})",
                state.sources.len(),
                state.sources,
                self.sources,
                behavior.source_names()
            )));
        }
        if f.manifest.config != self.cfg {
            tracing::warn!(path = %path.display(), "resuming with hyper-parameters that differ from the checkpoint's");
        }
        let restore_rng = |r: &RngState| -> Result<ChaCha8Rng> {
            r.restore().ok_or_else(|| AgentError::Corrupt {
                path: path.to_owned(),
                kind: CHECKPOINT_FORMAT,
                message: "bad RNG state".into(),
            })
        };
        let (update_rng, act_rng) = (
            restore_rng(&state.update_rng)?,
            restore_rng(&state.act_rng)?,
        );
        // Validate everything before touching any tensor, the replay's rows included.
        let mut restored = None;
        if let Some((len, cursor)) = state.replay {
            let mut from_file =
                ReplayBuffer::new(replay.capacity(), self.obs_dim, self.act_dim, self.sources)
                    .with_extra(replay.extra_dim());
            let st = f.tensors();
            let widths: Vec<(&str, usize)> = from_file
                .columns()
                .iter()
                .map(|(n, _, w)| (*n, *w))
                .collect();
            let mut cols = HashMap::new();
            for (name, width) in widths {
                let key = format!("replay.{name}");
                if width == 0 && st.tensor(&key).is_err() {
                    // An empty column that checkpoints before it existed lack (`extra`).
                    cols.insert(name.to_owned(), Vec::new());
                    continue;
                }
                let rows = st
                    .tensor(&key)
                    .map(|v| v.shape().first().copied().unwrap_or(0))
                    .unwrap_or(0);
                cols.insert(
                    name.to_owned(),
                    f.values(&st, &key, &[rows as i64, width as i64])?,
                );
            }
            from_file
                .restore(len, cursor, |n| cols.remove(n))
                .map_err(|m| f.mismatch(m))?;
            restored = Some(from_file);
        }
        // MAMBA's samples, validated before anything is changed too.
        let mut mamba_rings = None;
        if let Some(values) = &self.values {
            let m = state.mamba.as_ref().ok_or_else(|| {
                f.mismatch("it holds no value functions of the sources (not a MAMBA run)".into())
            })?;
            if m.adam_steps.len() != values.sources() {
                return Err(f.mismatch(format!(
                    "it has value functions of {} sources, this agent {}",
                    m.adam_steps.len(),
                    values.sources()
                )));
            }
            if let Some(samples) = &m.samples {
                if samples.len() != values.sources() {
                    return Err(f.mismatch(format!(
                        "it has value samples of {} sources, this agent {}",
                        samples.len(),
                        values.sources()
                    )));
                }
                let st = f.tensors();
                let d = values.obs_dim();
                let mut rings = Vec::new();
                for (k, &(len, cursor)) in samples.iter().enumerate() {
                    if len > values.capacity() || cursor >= values.capacity().max(1) {
                        return Err(f.mismatch(format!(
                            "source {k}'s {len} value samples (cursor {cursor}) do not fit this \
                             agent's {} per source",
                            values.capacity()
                        )));
                    }
                    let obs = f.values(
                        &st,
                        &format!("mamba.samples.{k}.obs"),
                        &[len as i64, d as i64],
                    )?;
                    let ret = f.values(&st, &format!("mamba.samples.{k}.ret"), &[len as i64])?;
                    rings.push(crate::mamba::SampleRing {
                        obs,
                        ret,
                        len,
                        cursor,
                    });
                }
                mamba_rings = Some(rings);
            }
        }
        let mamba_steps = state.mamba.as_ref().map(|m| m.adam_steps.clone());
        let packnet = self.read_packnet(&f, state.packnet)?;
        let mut named = named_mut_actor(&mut self.actor);
        named.extend(self.critics.named_params_mut("critic"));
        named.extend(self.targets.named_params_mut("target"));
        named.push(("log_alpha".into(), &mut self.log_alpha));
        named.extend(adam_named("adam.actor", &mut self.actor_opt));
        named.extend(adam_named("adam.critic", &mut self.critic_opt));
        named.extend(adam_named("adam.alpha", &mut self.alpha_opt));
        if let Some(h) = &mut self.haar {
            if state.haar_adam_steps.len() != 3 {
                return Err(f.mismatch(
                    "it holds no HAAR high level (its policy, soft Q-networks and optimisers)"
                        .into(),
                ));
            }
            named.extend(h.named_state_mut());
        }
        if let Some(values) = self.values.as_mut() {
            named.extend(values.named_state_mut(adam_named));
        }
        f.load_tensors(named)?;
        if let Some(h) = &mut self.haar {
            h.set_adam_steps(&state.haar_adam_steps)?;
        }
        if let Some(values) = self.values.as_mut() {
            for (opt, step) in values
                .opts_mut()
                .iter_mut()
                .zip(mamba_steps.unwrap_or_default())
            {
                opt.step = step;
            }
            if let Some(rings) = mamba_rings {
                values.rings = rings;
            }
        }
        self.set_packnet(packnet);
        self.actor_opt.step = state.adam_steps[0];
        self.critic_opt.step = state.adam_steps[1];
        self.alpha_opt.step = state.adam_steps[2];
        self.updates = state.updates;
        self.update_rng = update_rng;
        behavior.set_rng(act_rng);
        self.seed = state.seed;
        if let Some(rows) = restored {
            *replay = rows;
        }
        replay.restore_inserted(state.env_steps);
        Ok(())
    }

    /// Starts this fresh agent from the networks a full checkpoint of an earlier task of
    /// a sequence holds: actor, critics and target critics, and PackNet's masks where the
    /// checkpoint has them. Nothing else is taken: the optimisers, α, the RNG streams and
    /// the counters stay this agent's (fresh for the new task), and the checkpoint may have
    /// been trained with other source policies. Nothing is changed unless everything fits.
    pub fn inherit_networks(&mut self, path: &Path) -> Result<()> {
        let f = read_file(path, CHECKPOINT_FORMAT)?;
        if f.manifest.format != CHECKPOINT_FORMAT {
            return Err(f.mismatch(format!(
                "it is an `{}` file, not a full checkpoint",
                f.manifest.format
            )));
        }
        f.check_dims(self.obs_dim, self.act_dim)?;
        if architecture(&f.manifest.config) != architecture(&self.cfg) {
            let (a, c, k) = architecture(&f.manifest.config);
            return Err(f.mismatch(format!(
                "it has actor {a:?}, critics {c:?} x {k}; this agent has actor {:?}, critics {:?} x {}",
                self.cfg.actor_hidden, self.cfg.critic_hidden, self.cfg.critics
            )));
        }
        let state = f.manifest.state.clone();
        let packnet = self.read_packnet(&f, state.and_then(|s| s.packnet))?;
        let mut named = named_mut_actor(&mut self.actor);
        named.extend(self.critics.named_params_mut("critic"));
        named.extend(self.targets.named_params_mut("target"));
        f.load_tensors(named)?;
        self.set_packnet(packnet);
        Ok(())
    }

    /// PackNet's masks as the checkpoint `f` holds them (validated against this agent's
    /// actor, which is not touched); `None` when it has none.
    fn read_packnet(
        &self,
        f: &Loaded,
        state: Option<crate::packnet::PackNetState>,
    ) -> Result<Option<PackNet>> {
        let Some(state) = state else {
            return Ok(None);
        };
        let st = f.tensors();
        let params = self.actor.params();
        let mut owners = Vec::new();
        for p in params.iter().filter(|p| p.dim() >= 2) {
            let name = owner_name(owners.len());
            let v = f.values(&st, &name, &p.size())?;
            owners.push(tch::Tensor::from_slice(&v).view(p.size().as_slice()));
        }
        PackNet::restore(state, owners, &params)
            .map(Some)
            .map_err(|e| f.mismatch(e.to_string()))
    }

    /// Installs PackNet's masks read by [`Self::read_packnet`] once the actor's weights are
    /// loaded (the frozen entries keep the loaded values).
    fn set_packnet(&mut self, packnet: Option<PackNet>) {
        self.packnet = packnet.map(|mut p| {
            p.refresh(&self.actor.params());
            p
        });
    }

    /// Writes the actor alone, for use as a source policy ([`crate::ActorSource`]).
    pub fn export_actor(&self, path: &Path) -> Result<()> {
        export_actor_file(&self.actor, self.obs_dim, &self.cfg, path)
    }
}

fn owner_name(i: usize) -> String {
    format!("packnet.owner.{i}")
}
