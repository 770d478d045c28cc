use iob_agent::*;
use iob_config::*;
use iob_env::*;
fn main() {
    tch::set_num_threads(1);
    let args: Vec<String> = std::env::args().collect();
    let alg = if args[1] == "sac" {
        Algorithm::Sac
    } else {
        Algorithm::Iob
    };
    let sigma: f64 = args[2].parse().unwrap();
    let clip: f64 = args[3].parse().unwrap();
    let init_alpha: f64 = args[4].parse().unwrap();
    let cfg = AgentConfig {
        algorithm: alg,
        actor_hidden: vec![64, 64],
        critic_hidden: vec![64, 64],

        batch_size: 128,
        guidance_start: 0,
        random_steps: 500,
        replay_capacity: 50_000,
        learning_rate: 1e-3,
        init_alpha,
        updates_per_step: std::env::var("UPS")
            .map(|v| v.parse().unwrap())
            .unwrap_or(1.0),
        critics: std::env::var("K").map(|v| v.parse().unwrap()).unwrap_or(4),
        guidance_samples: std::env::var("M").map(|v| v.parse().unwrap()).unwrap_or(5),
        log_std_min: std::env::var("LSMIN")
            .map(|v| v.parse().unwrap())
            .unwrap_or(-20.0),
        beta: std::env::var("BETA")
            .map(|v| v.parse().unwrap())
            .unwrap_or(30.0),
        ..AgentConfig::default()
    };
    let oracle = |obs: &[f64]| -> Vec<f64> {
        (0..2)
            .map(|i| ((obs[2 + i] - obs[i]) / 0.1).clamp(-1.0, 1.0))
            .collect()
    };
    let sources: Vec<Box<dyn SourcePolicy>> = if alg == Algorithm::Sac {
        vec![]
    } else {
        vec![Box::new(
            ScriptedSource::new("oracle", 4, 2, sigma, clip, Box::new(oracle)).unwrap(),
        )]
    };
    for seed in 0..3 {
        let sources: Vec<Box<dyn SourcePolicy>> = if alg == Algorithm::Sac {
            vec![]
        } else {
            vec![Box::new(
                ScriptedSource::new("oracle", 4, 2, sigma, clip, Box::new(oracle)).unwrap(),
            )]
        };
        let mut agent = Agent::new(&cfg, 4, 2, sources, tch::Device::Cpu, seed).unwrap();
        let mut env = PointReach::new(seed);
        let mut ev = PointReach::new(1000 + seed);
        let mut obs = env.reset().unwrap();
        let mut last = None;
        for t in 1..=4000u64 {
            let act = agent.act(&obs, Mode::Explore).unwrap();
            let step = env.step(&act.action).unwrap();
            let ended = step.truncated;
            agent
                .observe(&Transition {
                    obs: obs.clone(),
                    action: act.action,
                    reward: step.reward,
                    next_obs: step.obs.clone(),
                    terminated: false,
                    truncated: step.truncated,
                    source_mean: act.source_mean,
                    source_log_std: act.source_log_std,
                })
                .unwrap();
            obs = if ended {
                env.reset().unwrap()
            } else {
                step.obs
            };
            if agent.ready_to_update() {
                for _ in 0..(agent.config().updates_per_step as usize) {
                    last = Some(agent.update(t).unwrap());
                }
            }
            if t % 250 == 0 {
                let e = evaluate(&mut agent, &mut ev, 10).unwrap();
                let m = last.clone();
                println!(
                    "seed {seed} t {t} succ {} ret {:.1} frac {:?} kl {:?} alpha {:?} q {:?}",
                    e.success_rate,
                    e.mean_return,
                    m.as_ref().map(|m| m.guidance_fractions.clone()),
                    m.as_ref().and_then(|m| m.kl),
                    m.as_ref().map(|m| m.alpha),
                    m.as_ref().map(|m| m.q_mean)
                );

                if e.success_rate >= 0.9 {
                    break;
                }
            }
        }
    }
}
