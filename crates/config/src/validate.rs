//! Range checks: every value a run depends on is checked once, at load, with the key named.

use std::path::PathBuf;

use crate::{AgentConfig, DistributedConfig, RunConfig, RunSection, SourceConfig};

/// A config that cannot be used, with the file and (where it applies) the key at fault.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("config file {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("config file {path}: `{key}` {message}")]
    Invalid {
        path: PathBuf,
        key: String,
        message: String,
    },
}

/// A failed check: the dotted key and what is wrong with it.
type Invalid = (String, String);

fn check(ok: bool, key: &str, message: impl Into<String>) -> Result<(), Invalid> {
    if ok {
        Ok(())
    } else {
        Err((key.to_owned(), message.into()))
    }
}

fn positive(value: f64, key: &str) -> Result<(), Invalid> {
    check(
        value.is_finite() && value > 0.0,
        key,
        format!("must be a positive number, got {value}"),
    )
}

fn in_unit_interval(value: f64, key: &str, open_right: bool) -> Result<(), Invalid> {
    let ok = value.is_finite()
        && value >= 0.0
        && if open_right {
            value < 1.0
        } else {
            value <= 1.0
        };
    let range = if open_right { "[0, 1)" } else { "[0, 1]" };
    check(ok, key, format!("must be in {range}, got {value}"))
}

impl RunConfig {
    /// Folds the deprecated `distributed.samples_per_insert` into `agent.updates_per_step`,
    /// the one key for that ratio: equal values (what every resolved config of an earlier
    /// run holds) are accepted, a value written without `agent.updates_per_step` stands in
    /// for it, and two different values are refused with both keys named. Afterwards the
    /// deprecated field is `None`, so that a config read back equals one that never had it.
    pub(crate) fn resolve_deprecated(&mut self, text: &str) -> Result<(), Invalid> {
        const OLD: &str = "distributed.samples_per_insert";
        let Some(old) = self.distributed.deprecated_samples_per_insert.take() else {
            return Ok(());
        };
        positive(old, OLD)?;
        let updates_written = toml::from_str::<toml::Table>(text)
            .ok()
            .and_then(|t| t.get("agent")?.get("updates_per_step").cloned())
            .is_some();
        if !updates_written {
            self.agent.updates_per_step = old;
            return Ok(());
        }
        let new = self.agent.updates_per_step;
        check(
            old == new,
            OLD,
            format!(
                "(deprecated) is {old} but `agent.updates_per_step` is {new}: both keys name \
                 the gradient updates per environment step, which `iob train` and the \
                 distributed learner now both take from `agent.updates_per_step`; remove \
                 `{OLD}`"
            ),
        )
    }

    pub(crate) fn validate(&self) -> Result<(), Invalid> {
        self.run.validate()?;
        check(
            !self.env.task.is_empty(),
            "env.task",
            "must name a task (see `iob env list`)",
        )?;
        check(
            self.env.envs_per_actor >= 1,
            "env.envs_per_actor",
            "must be at least 1",
        )?;
        self.agent.validate()?;
        for (i, source) in self.sources.iter().enumerate() {
            source.validate(i)?;
        }
        check(
            !matches!(self.agent.algorithm, crate::Algorithm::Sac) || self.sources.is_empty(),
            "sources",
            "must be empty when agent.algorithm = \"sac\" (SAC reuses no policies)",
        )?;
        check(
            !self.agent.algorithm.rolls_out_sources() || !self.sources.is_empty(),
            "sources",
            "needs at least one [[sources]] entry for MAMBA, which learns the value of each \
             source policy and bootstraps from their maximum",
        )?;
        check(
            matches!(self.agent.algorithm, crate::Algorithm::Sac) || !self.sources.is_empty(),
            "sources",
            "needs at least one [[sources]] entry for CUP, IOB, MULTIPOLAR and HAAR (HAAR's \
             options are the source policies)",
        )?;
        if let Some(c) = &self.continual {
            check(c.tasks >= 1, "continual.tasks", "must be at least 1")?;
            check(
                c.task_index < c.tasks,
                "continual.task_index",
                format!("must be below continual.tasks ({})", c.tasks),
            )?;
            check(
                c.inherit.is_some() == (c.task_index > 0),
                "continual.inherit",
                "must name the previous task's checkpoint exactly when continual.task_index > 0",
            )?;
            check(
                c.retrain_steps < self.run.total_env_steps,
                "continual.retrain_steps",
                format!(
                    "must be below run.total_env_steps ({})",
                    self.run.total_env_steps
                ),
            )?;
            check(
                c.curve_episodes == 0
                    || (c.sequence.len() == c.tasks
                        && c.sequence.get(c.task_index) == Some(&self.env.task)),
                "continual.sequence",
                "must list the continual.tasks tasks, env.task at continual.task_index, when \
                 continual.curve_episodes > 0",
            )?;
            // MULTIPOLAR's policy is built on a fixed set of sources, HAAR's options are the
            // sources and MAMBA learns one value function per source: none of them fits a
            // sequence whose tasks are learned by one packed actor.
            let unfit = match self.agent.algorithm {
                crate::Algorithm::Multipolar => Some("MULTIPOLAR"),
                crate::Algorithm::Haar => Some("HAAR"),
                crate::Algorithm::Mamba => Some("MAMBA"),
                _ => None,
            };
            check(
                unfit.is_none(),
                "agent.algorithm",
                format!(
                    "{} cannot learn a continual sequence (only SAC, CUP and IOB can)",
                    unfit.unwrap_or_default()
                ),
            )?;
            check(
                c.method == crate::ContinualMethod::PacknetIob || self.sources.is_empty(),
                "sources",
                "must be empty for continual.method finetune and packnet",
            )?;
            check(
                c.method != crate::ContinualMethod::PacknetIob
                    || self.sources.len() == c.task_index,
                "sources",
                format!(
                    "must be the {} earlier tasks' policies for continual.method packnet-iob",
                    c.task_index
                ),
            )?;
        }
        self.distributed.validate()
    }
}

impl RunSection {
    fn validate(&self) -> Result<(), Invalid> {
        check(!self.name.is_empty(), "run.name", "must not be empty")?;
        check(
            self.total_env_steps > 0,
            "run.total_env_steps",
            "must be positive",
        )?;
        check(self.log_every > 0, "run.log_every", "must be positive")?;
        check(
            self.eval_every == 0 || self.eval_episodes > 0,
            "run.eval_episodes",
            "must be positive when run.eval_every is set",
        )?;
        if let Some(s) = self.stop_at_success {
            check(
                s.is_finite() && s > 0.0 && s <= 1.0,
                "run.stop_at_success",
                format!("must be in (0, 1], got {s}"),
            )?;
        }
        let device_ok = self.device == "cpu"
            || self.device == "cuda"
            || self
                .device
                .strip_prefix("cuda:")
                .is_some_and(|n| n.parse::<usize>().is_ok());
        check(
            device_ok,
            "run.device",
            format!(
                "must be \"cpu\", \"cuda\" or \"cuda:N\", got {:?}",
                self.device
            ),
        )
    }
}

impl AgentConfig {
    fn validate(&self) -> Result<(), Invalid> {
        check(
            !self.actor_hidden.is_empty() && self.actor_hidden.iter().all(|&w| w > 0),
            "agent.actor_hidden",
            "must list at least one positive layer width",
        )?;
        check(
            !self.critic_hidden.is_empty() && self.critic_hidden.iter().all(|&w| w > 0),
            "agent.critic_hidden",
            "must list at least one positive layer width",
        )?;
        check(self.critics >= 1, "agent.critics", "must be at least 1")?;
        check(
            self.batch_size >= 1,
            "agent.batch_size",
            "must be at least 1",
        )?;
        positive(self.learning_rate, "agent.learning_rate")?;
        in_unit_interval(self.gamma, "agent.gamma", true)?;
        check(
            self.tau > 0.0 && self.tau <= 1.0,
            "agent.tau",
            format!("must be in (0, 1], got {}", self.tau),
        )?;
        positive(self.init_alpha, "agent.init_alpha")?;
        if let Some(lr) = self.alpha_learning_rate {
            positive(lr, "agent.alpha_learning_rate")?;
        }
        if let Some(h) = self.target_entropy {
            check(h.is_finite(), "agent.target_entropy", "must be finite")?;
        }
        for (value, key) in [
            (self.log_std_min, "agent.log_std_min"),
            (self.log_std_max, "agent.log_std_max"),
        ] {
            check(
                value.is_finite(),
                key,
                format!("must be a finite number, got {value}"),
            )?;
        }
        check(
            self.log_std_min < self.log_std_max,
            "agent.log_std_min",
            format!(
                "must be below agent.log_std_max ({} >= {})",
                self.log_std_min, self.log_std_max
            ),
        )?;
        check(
            self.beta.is_finite() && self.beta >= 0.0,
            "agent.beta",
            format!("must be >= 0, got {}", self.beta),
        )?;
        positive(self.beta_cap, "agent.beta_cap")?;
        check(
            self.warmup_block >= 1,
            "agent.warmup_block",
            "must be at least 1",
        )?;
        in_unit_interval(self.epsilon, "agent.epsilon", false)?;
        check(
            self.guidance_hold >= 1,
            "agent.guidance_hold",
            "must be at least 1 (1 is Algorithm 1: a new guidance choice at every state)",
        )?;
        check(
            self.guidance_hold == 1 || self.algorithm == crate::Algorithm::Iob,
            "agent.guidance_hold",
            format!(
                "only IOB's Behavior-π acts from the guidance policy; {:?} does not (remove the key or set it to 1)",
                self.algorithm
            ),
        )?;
        check(
            self.guidance_margin.is_finite() && self.guidance_margin >= 0.0,
            "agent.guidance_margin",
            format!(
                "must be >= 0 (0 is eq. 6's argmax), got {}",
                self.guidance_margin
            ),
        )?;
        check(
            self.guidance_margin == 0.0 || self.algorithm.uses_guidance(),
            "agent.guidance_margin",
            format!(
                "only CUP and IOB choose a guidance policy by eq. 6; {:?} does not (remove the key)",
                self.algorithm
            ),
        )?;
        check(
            self.kl_form == crate::KlForm::Full || self.algorithm.uses_guidance(),
            "agent.kl_form",
            format!(
                "only CUP and IOB add eq. 7's KL to the actor loss; {:?} has none (remove the key)",
                self.algorithm
            ),
        )?;
        check(
            self.guidance_samples >= 1,
            "agent.guidance_samples",
            "must be at least 1",
        )?;
        positive(self.updates_per_step, "agent.updates_per_step")?;
        in_unit_interval(self.mamba_lambda, "agent.mamba_lambda", false)?;
        in_unit_interval(self.mamba_rollout_share, "agent.mamba_rollout_share", false)?;
        check(
            self.haar_interval >= 1,
            "agent.haar_interval",
            "must be at least 1 (the environment steps k each HAAR option is held for)",
        )?;
        check(
            self.haar_entropy_fraction.is_finite()
                && self.haar_entropy_fraction >= 0.0
                && self.haar_entropy_fraction < 1.0,
            "agent.haar_entropy_fraction",
            format!("must be in [0, 1), got {}", self.haar_entropy_fraction),
        )?;
        check(
            self.replay_capacity >= self.batch_size,
            "agent.replay_capacity",
            format!(
                "must hold at least one batch ({} < batch_size {})",
                self.replay_capacity, self.batch_size
            ),
        )
    }
}

impl SourceConfig {
    fn validate(&self, index: usize) -> Result<(), Invalid> {
        match self {
            SourceConfig::Scripted { task, sigma, clip } => {
                check(
                    !task.is_empty(),
                    &format!("sources[{index}].task"),
                    "must name a task",
                )?;
                positive(*sigma, &format!("sources[{index}].sigma"))?;
                check(
                    clip.is_finite() && *clip > 0.0 && *clip < 1.0,
                    &format!("sources[{index}].clip"),
                    format!("must be in (0, 1) so that atanh stays finite, got {clip}"),
                )
            }
            SourceConfig::Checkpoint { path } => check(
                !path.as_os_str().is_empty(),
                &format!("sources[{index}].path"),
                "must name an exported actor file",
            ),
            SourceConfig::Random => Ok(()),
        }
    }
}

impl DistributedConfig {
    fn validate(&self) -> Result<(), Invalid> {
        check(
            self.listen.parse::<std::net::SocketAddr>().is_ok(),
            "distributed.listen",
            format!(
                "must be an address like 127.0.0.1:50051, got {:?}",
                self.listen
            ),
        )?;
        check(self.actors >= 1, "distributed.actors", "must be at least 1")?;
        check(
            self.batch_transitions >= 1,
            "distributed.batch_transitions",
            "must be at least 1",
        )?;
        check(
            self.weights_every >= 1,
            "distributed.weights_every",
            "must be at least 1",
        )?;
        positive(self.rate_tolerance, "distributed.rate_tolerance")?;
        check(
            self.tls_cert.is_some() == self.tls_key.is_some(),
            "distributed.tls_cert",
            "and distributed.tls_key must be given together",
        )
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use crate::{Algorithm, GuidancePrecision, RunConfig};

    fn parse(text: &str) -> Result<RunConfig, String> {
        RunConfig::parse(text, Path::new("test.toml")).map_err(|e| e.to_string())
    }

    const SOURCES: &str = "[[sources]]\nkind = \"scripted\"\ntask = \"reach-v3\"\n";

    #[test]
    fn defaults_are_the_papers_table_1() {
        let c = parse(SOURCES).unwrap();
        let a = &c.agent;
        assert_eq!(a.batch_size, 1280);
        assert_eq!(a.actor_hidden, vec![400, 400, 400]);
        assert_eq!(a.critic_hidden, vec![400, 400, 400]);
        assert_eq!(a.learning_rate, 3e-4);
        assert_eq!(a.gamma, 0.99);
        assert_eq!(a.beta, 30.0);
        assert_eq!(a.critics, 4);
        assert_eq!(a.epsilon, 0.2);
        assert_eq!(a.guidance_samples, 5);
        assert_eq!(a.algorithm, Algorithm::Iob);
        assert_eq!(a.guidance_precision, GuidancePrecision::Fp32);
        assert_eq!(a.td_target_precision, GuidancePrecision::Fp32);
    }

    #[test]
    fn guidance_precision_is_a_config_choice() {
        let c = parse(&format!(
            "{SOURCES}[agent]\nguidance_precision = \"bf16\"\n"
        ))
        .unwrap();
        assert_eq!(c.agent.guidance_precision, GuidancePrecision::Bf16);
        let err = parse(&format!(
            "{SOURCES}[agent]\nguidance_precision = \"fp16\"\n"
        ))
        .unwrap_err();
        assert!(err.contains("fp16") && err.contains("bf16"), "{err}");
        let c = parse(&format!(
            "{SOURCES}[agent]\ntd_target_precision = \"auto\"\n"
        ))
        .unwrap();
        assert_eq!(c.agent.td_target_precision, GuidancePrecision::Auto);
    }

    #[test]
    fn guidance_hold_is_refused_below_one_and_outside_iob() {
        let c = parse(&format!("{SOURCES}[agent]\nguidance_hold = 10\n")).unwrap();
        assert_eq!(c.agent.guidance_hold, 10);
        let err = parse(&format!("{SOURCES}[agent]\nguidance_hold = 0\n")).unwrap_err();
        assert!(err.contains("`agent.guidance_hold`"), "{err}");
        let err = parse(&format!(
            "{SOURCES}[agent]\nalgorithm = \"cup\"\nguidance_hold = 10\n"
        ))
        .unwrap_err();
        assert!(
            err.contains("`agent.guidance_hold`") && err.contains("Cup"),
            "{err}"
        );
    }

    #[test]
    fn kl_form_parses_and_is_refused_where_there_is_no_kl() {
        assert_eq!(parse(SOURCES).unwrap().agent.kl_form, crate::KlForm::Full);
        let c = parse(&format!("{SOURCES}[agent]\nkl_form = \"mean\"\n")).unwrap();
        assert_eq!(c.agent.kl_form, crate::KlForm::Mean);
        let err = parse(&format!("{SOURCES}[agent]\nkl_form = \"sigma\"\n")).unwrap_err();
        assert!(err.contains("sigma") && err.contains("mean"), "{err}");
        let err = parse("[agent]\nalgorithm = \"sac\"\nkl_form = \"mean\"\n").unwrap_err();
        assert!(
            err.contains("`agent.kl_form`") && err.contains("Sac"),
            "{err}"
        );
    }

    #[test]
    fn guidance_margin_is_eq_6_at_zero_and_refused_where_nothing_is_chosen() {
        assert_eq!(parse(SOURCES).unwrap().agent.guidance_margin, 0.0);
        let c = parse(&format!("{SOURCES}[agent]\nguidance_margin = 0.01\n")).unwrap();
        assert_eq!(c.agent.guidance_margin, 0.01);
        let err = parse(&format!("{SOURCES}[agent]\nguidance_margin = -0.1\n")).unwrap_err();
        assert!(
            err.contains("`agent.guidance_margin`") && err.contains("-0.1"),
            "{err}"
        );
        let err = parse("[agent]\nalgorithm = \"sac\"\nguidance_margin = 0.01\n").unwrap_err();
        assert!(
            err.contains("`agent.guidance_margin`") && err.contains("Sac"),
            "{err}"
        );
    }

    #[test]
    fn unknown_keys_name_the_key_and_the_file() {
        let err = parse("[agent]\nbatchsize = 3\n").unwrap_err();
        assert!(
            err.contains("test.toml") && err.contains("batchsize"),
            "{err}"
        );
    }

    #[test]
    fn out_of_range_values_name_the_key() {
        let err = parse(&format!("{SOURCES}[agent]\nepsilon = 1.5\n")).unwrap_err();
        assert!(
            err.contains("`agent.epsilon`") && err.contains("1.5"),
            "{err}"
        );
        let err = parse(&format!("{SOURCES}[agent]\ngamma = 1.0\n")).unwrap_err();
        assert!(err.contains("`agent.gamma`"), "{err}");
        let err = parse("[[sources]]\nkind = \"scripted\"\ntask = \"push-v3\"\nclip = 1.0\n")
            .unwrap_err();
        assert!(err.contains("`sources[0].clip`"), "{err}");
        let err = parse(&format!("{SOURCES}[distributed]\nlisten = \"nowhere\"\n")).unwrap_err();
        assert!(err.contains("`distributed.listen`"), "{err}");
    }

    #[test]
    fn algorithms_and_sources_must_agree() {
        assert!(
            parse("[agent]\nalgorithm = \"iob\"\n")
                .unwrap_err()
                .contains("needs at least one")
        );
        assert!(
            parse(&format!("{SOURCES}[agent]\nalgorithm = \"sac\"\n"))
                .unwrap_err()
                .contains("must be empty")
        );
        let c = parse("[agent]\nalgorithm = \"sac\"\n").unwrap();
        assert_eq!(c.agent.effective_epsilon(), 0.0);
        // MULTIPOLAR aggregates the sources' actions: none is an error; it never guides.
        let err = parse("[agent]\nalgorithm = \"multipolar\"\n").unwrap_err();
        assert!(
            err.contains("needs at least one") && err.contains("MULTIPOLAR"),
            "{err}"
        );
        let c = parse(&format!("{SOURCES}[agent]\nalgorithm = \"multipolar\"\n")).unwrap();
        assert_eq!(c.agent.algorithm, crate::Algorithm::Multipolar);
        assert_eq!(c.agent.effective_epsilon(), 0.0);
        // HAAR's options are the sources: none is an error; k = 0 too.
        let err = parse("[agent]\nalgorithm = \"haar\"\n").unwrap_err();
        assert!(
            err.contains("needs at least one") && err.contains("HAAR"),
            "{err}"
        );
        let err = parse(&format!(
            "{SOURCES}[agent]\nalgorithm = \"haar\"\nhaar_interval = 0\n"
        ))
        .unwrap_err();
        assert!(
            err.contains("agent.haar_interval") && err.contains("at least 1"),
            "{err}"
        );
        let c = parse(&format!(
            "{SOURCES}[agent]\nalgorithm = \"haar\"\nhaar_interval = 5\nhaar_finetune = false\n"
        ))
        .unwrap();
        assert_eq!(c.agent.algorithm, crate::Algorithm::Haar);
        assert_eq!((c.agent.haar_interval, c.agent.haar_finetune), (5, false));
        // The paper's form by default: every 10 steps, the low level fine-tuned.
        let c = parse(&format!("{SOURCES}[agent]\nalgorithm = \"haar\"\n")).unwrap();
        assert_eq!((c.agent.haar_interval, c.agent.haar_finetune), (10, true));
        assert_eq!(c.agent.effective_epsilon(), 0.0);
        // MAMBA learns its sources' values: none is an error, named as MAMBA's; it never
        // guides, and λ defaults to 0.9.
        let err = parse("[agent]\nalgorithm = \"mamba\"\n").unwrap_err();
        assert!(
            err.contains("`sources`")
                && err.contains("needs at least one")
                && err.contains("MAMBA"),
            "{err}"
        );
        let c = parse(&format!("{SOURCES}[agent]\nalgorithm = \"mamba\"\n")).unwrap();
        assert_eq!(c.agent.algorithm, crate::Algorithm::Mamba);
        assert!(c.agent.algorithm.rolls_out_sources());
        assert_eq!(c.agent.effective_epsilon(), 0.0);
        assert_eq!(
            (c.agent.mamba_lambda, c.agent.mamba_rollout_share),
            (0.9, 0.5)
        );
        assert_eq!(parse(&c.to_toml()).unwrap(), c);
    }

    #[test]
    fn haar_and_mamba_are_refused_inside_a_continual_sequence() {
        let continual = "[continual]\nmethod = \"packnet-iob\"\ntask_index = 1\ntasks = 2\n\
                         inherit = \"prev/full.safetensors\"\n";
        for (algorithm, name) in [
            ("haar", "HAAR"),
            ("mamba", "MAMBA"),
            ("multipolar", "MULTIPOLAR"),
        ] {
            let err = parse(&format!(
                "{SOURCES}[agent]\nalgorithm = \"{algorithm}\"\n{continual}"
            ))
            .unwrap_err();
            assert!(
                err.contains("`agent.algorithm`")
                    && err.contains(&format!("{name} cannot learn a continual sequence")),
                "{err}"
            );
        }
        let c = parse(&format!(
            "{SOURCES}[agent]\nalgorithm = \"iob\"\n{continual}"
        ))
        .unwrap();
        assert!(c.continual.is_some());
    }

    #[test]
    fn mamba_lambda_and_rollout_share_must_be_in_the_unit_interval() {
        let mamba = format!("{SOURCES}[agent]\nalgorithm = \"mamba\"\n");
        for ok in ["0.0", "0.5", "1.0"] {
            let c = parse(&format!(
                "{mamba}mamba_lambda = {ok}\nmamba_rollout_share = {ok}\n"
            ))
            .unwrap();
            assert_eq!(c.agent.mamba_lambda, ok.parse::<f64>().unwrap());
        }
        for (key, bad) in [
            ("mamba_lambda", "1.5"),
            ("mamba_lambda", "-0.1"),
            ("mamba_lambda", "nan"),
            ("mamba_rollout_share", "2.0"),
        ] {
            let err = parse(&format!("{mamba}{key} = {bad}\n")).unwrap_err();
            assert!(
                err.contains(&format!("`agent.{key}`")) && err.contains("[0, 1]"),
                "{err}"
            );
        }
    }

    #[test]
    fn resolved_config_round_trips() {
        let c = parse(&format!("{SOURCES}[run]\nseed = 9\n")).unwrap();
        let again = parse(&c.to_toml()).unwrap();
        assert_eq!(c, again);
    }

    #[test]
    fn stop_at_success_is_a_rate_in_the_half_open_unit_interval() {
        let c = parse(&format!("{SOURCES}[run]\nstop_at_success = 0.9\n")).unwrap();
        assert_eq!(c.run.stop_at_success, Some(0.9));
        assert_eq!(parse(&c.to_toml()).unwrap(), c);
        assert_eq!(parse(SOURCES).unwrap().run.stop_at_success, None);
        for bad in ["0.0", "1.5", "-0.1"] {
            let err = parse(&format!("{SOURCES}[run]\nstop_at_success = {bad}\n")).unwrap_err();
            assert!(
                err.contains("`run.stop_at_success`") && err.contains("(0, 1]"),
                "{err}"
            );
        }
    }

    #[test]
    fn evaluations_run_on_a_thread_unless_inline_is_asked_for() {
        use crate::EvaluatorMode;
        assert_eq!(parse(SOURCES).unwrap().run.evaluator, EvaluatorMode::Thread);
        let c = parse(&format!("{SOURCES}[run]\nevaluator = \"inline\"\n")).unwrap();
        assert_eq!(c.run.evaluator, EvaluatorMode::Inline);
        assert_eq!(parse(&c.to_toml()).unwrap(), c);
        let err = parse(&format!("{SOURCES}[run]\nevaluator = \"process\"\n")).unwrap_err();
        assert!(err.contains("evaluator"), "{err}");
    }

    #[test]
    fn deprecated_samples_per_insert_is_accepted_when_it_agrees() {
        // What the resolved config of every earlier run holds: both keys, equal.
        let both = "[agent]\nupdates_per_step = 1.0\n[distributed]\nsamples_per_insert = 1.0\n";
        let old = parse(&format!("{SOURCES}{both}")).unwrap();
        assert_eq!(old, parse(SOURCES).unwrap(), "the old key leaves no trace");
        let both = "[agent]\nupdates_per_step = 0.5\n[distributed]\nsamples_per_insert = 0.5\n";
        assert_eq!(
            parse(&format!("{SOURCES}{both}"))
                .unwrap()
                .agent
                .updates_per_step,
            0.5
        );
        // Written alone, the old key stands in for the new one.
        let alone = parse(&format!(
            "{SOURCES}[distributed]\nsamples_per_insert = 2.0\n"
        ))
        .unwrap();
        assert_eq!(alone.agent.updates_per_step, 2.0);
        // It is never written again, so a resolved config has only the new key.
        let text = alone.to_toml();
        assert!(!text.contains("samples_per_insert"), "{text}");
        assert!(text.contains("updates_per_step = 2.0"), "{text}");
        assert_eq!(parse(&text).unwrap(), alone);
    }

    #[test]
    fn deprecated_samples_per_insert_that_disagrees_names_both_keys() {
        let text = format!(
            "{SOURCES}[agent]\nupdates_per_step = 1.0\n[distributed]\nsamples_per_insert = 2.0\n"
        );
        let err = parse(&text).unwrap_err();
        assert!(
            err.contains("test.toml")
                && err.contains("`distributed.samples_per_insert`")
                && err.contains("`agent.updates_per_step`")
                && err.contains("deprecated"),
            "{err}"
        );
        let err = parse(&format!(
            "{SOURCES}[distributed]\nsamples_per_insert = -1.0\n"
        ))
        .unwrap_err();
        assert!(err.contains("`distributed.samples_per_insert`"), "{err}");
    }

    #[test]
    fn shipped_configs_load() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                RunConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
                n += 1;
            }
        }
        assert!(n >= 1, "no configs found in {}", dir.display());
    }
}
