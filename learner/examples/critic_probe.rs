//! Diagnostic: where a run's critics are wrong. Loads a checkpoint of a `learner train` run and
//! compares, over its whole replay buffer, the critics' Q(s, a) with the discounted return the
//! episode actually collected from that transition on (Monte Carlo, truncated at the episode's
//! end) and with the soft TD target, grouped by the kind of state.
//!
//! ```text
//! cargo run --release -p learner --example critic_probe -- <run dir> [checkpoint step]
//! ```
//!
//! A critic that tracks its targets but sits far above the returns overestimates; one whose
//! targets run away from the returns in one group only names where the bootstrapping loop is.

use anyhow::Context;
use learner::insertion::build::{build_insertion_env, skill_cache_dir};
use learner::insertion::env::{DMP_GATE_INDEX, DMP_PARAMS_OBS, FROZEN_FLAG_INDEX, PROGRESS_INDEX};
use learner::sac::{Trainer, TwinCritic};
use shared::config::{ControllerConfig, LearnerConfig};
use std::path::{Path, PathBuf};
use tch::{Device, Kind, Tensor};

#[derive(Default)]
struct Group {
    n: usize,
    q: f64,
    target: f64,
    ret: f64,
    q_minus_ret_sq: f64,
    q_max: f64,
}

impl Group {
    fn add(&mut self, q: f64, target: f64, ret: f64) {
        self.n += 1;
        self.q += q;
        self.target += target;
        self.ret += ret;
        self.q_minus_ret_sq += (q - ret).powi(2);
        self.q_max = if self.n == 1 { q } else { self.q_max.max(q) };
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let run = PathBuf::from(
        args.get(1)
            .context("usage: critic_probe <run dir> [step]")?,
    );
    let cfg: LearnerConfig = shared::config::load(run.join("config.toml"))?;
    let controller: ControllerConfig = shared::config::load(run.join("controller.toml"))?;
    let env = build_insertion_env(&cfg, &controller, Some(&skill_cache_dir(&run)))?;
    let mut tr = Trainer::new(env, &cfg.sac, cfg.seed);
    let ckpt = match args.get(2) {
        Some(step) => run
            .join("checkpoints")
            .join(format!("step-{:012}", step.parse::<u64>()?)),
        None => {
            learner::sac::checkpoint::latest(&run.join("checkpoints"))?.context("no checkpoint")?
        }
    };
    tr.load_checkpoint(Path::new(&ckpt))?;
    let gamma = cfg.sac.gamma;
    let alpha = tr.agent.alpha();
    let buf = &tr.buffer;
    let n = buf.len();
    let (o, a) = (buf.obs_dim(), buf.act_dim());
    println!(
        "{}: {n} transitions, alpha {alpha:.4}, updates {}",
        ckpt.display(),
        tr.agent.updates
    );

    // Monte Carlo returns, backwards; an episode ends where the next entry's observation is
    // not this entry's next observation (or at a terminal).
    let mut ret = vec![0.0f64; n];
    let mut running = 0.0;
    for i in (0..n).rev() {
        let (_, _, r, next, term) = buf.get(i);
        let continues = !term && i + 1 < n && buf.get(i + 1).0 == next;
        running = f64::from(r) + if continues { gamma * running } else { 0.0 };
        ret[i] = running;
    }

    let names = [
        "all",
        "gate=1 (first step, DMP free)",
        "frozen=1",
        "frozen=0",
        "terminal success (r>50)",
        "terminal collision",
        "progress < 0.25",
        "progress 0.25-0.75",
        "progress > 0.75",
    ];
    let mut groups: Vec<Group> = (0..names.len()).map(|_| Group::default()).collect();
    let chunk = 4096;
    let mut noise_rng = learner::sac::rng::Stream::new(0, 77);
    for start in (0..n).step_by(chunk) {
        let m = chunk.min(n - start);
        let (mut obs, mut act, mut rew, mut next, mut term) = (
            Vec::with_capacity(m * o),
            Vec::with_capacity(m * a),
            Vec::with_capacity(m),
            Vec::with_capacity(m * o),
            Vec::with_capacity(m),
        );
        for i in start..start + m {
            let (s, act_i, r, s2, d) = buf.get(i);
            obs.extend_from_slice(s);
            act.extend_from_slice(act_i);
            rew.push(r);
            next.extend_from_slice(s2);
            term.push(if d { 1.0f32 } else { 0.0 });
        }
        let t = |v: &[f32], w: usize| Tensor::from_slice(v).view([m as i64, w as i64]);
        let (obs_t, act_t, next_t) = (t(&obs, o), t(&act, a), t(&next, o));
        let mut noise = vec![0.0f32; m * a];
        noise_rng.fill_normal(&mut noise);
        let (q, y) = tch::no_grad(|| {
            let agent = &tr.agent;
            let q = TwinCritic::min_q(&agent.critic.forward(&obs_t, &agent.gated(&act_t, &obs_t)));
            let (a_next, logp_next) = agent.actor.sample(&next_t, &t(&noise, a));
            let a_next = agent.gated(&a_next, &next_t);
            let q_next = TwinCritic::min_q(&agent.critic_target.forward(&next_t, &a_next));
            let y = learner::sac::td_target(
                &t(&rew, 1),
                &t(&term, 1),
                &q_next,
                &logp_next,
                gamma,
                alpha,
            );
            (q, y)
        });
        let q: Vec<f32> = Vec::try_from(q.to_kind(Kind::Float).to_device(Device::Cpu).view([-1]))?;
        let y: Vec<f32> = Vec::try_from(y.to_kind(Kind::Float).view([-1]))?;
        for k in 0..m {
            let i = start + k;
            let s = &obs[k * o..(k + 1) * o];
            let (qv, yv, rv) = (f64::from(q[k]), f64::from(y[k]), ret[i]);
            let mut add = |g: usize| groups[g].add(qv, yv, rv);
            add(0);
            if s[DMP_GATE_INDEX] > 0.5 {
                add(1);
            }
            add(if s[FROZEN_FLAG_INDEX] > 0.5 { 2 } else { 3 });
            if term[k] > 0.5 {
                add(if rew[k] > 50.0 { 4 } else { 5 });
            }
            let p = s[PROGRESS_INDEX];
            add(if p < 0.25 {
                6
            } else if p <= 0.75 {
                7
            } else {
                8
            });
        }
    }
    // The DMP parameters in force over the last frozen stretch (the ones Algorithm 1 kept).
    if let Some(i) = (0..n)
        .rev()
        .find(|&i| buf.get(i).0[FROZEN_FLAG_INDEX] > 0.5)
    {
        let params = &buf.get(i).0[DMP_PARAMS_OBS];
        let text: Vec<String> = params.iter().map(|p| format!("{p:.4}")).collect();
        println!("last frozen DMP parameters (PROBE_DMP): {}", text.join(","));
    }
    println!(
        "| group | n | mean Q | mean TD target | mean MC return | rms(Q - return) | max Q |\n| --- | ---: | ---: | ---: | ---: | ---: | ---: |"
    );
    for (name, g) in names.iter().zip(&groups) {
        if g.n == 0 {
            continue;
        }
        let k = g.n as f64;
        println!(
            "| {name} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
            g.n,
            g.q / k,
            g.target / k,
            g.ret / k,
            (g.q_minus_ret_sq / k).sqrt(),
            g.q_max
        );
    }
    Ok(())
}
