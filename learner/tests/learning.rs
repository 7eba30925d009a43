//! RLPD learns: a 2-D point mass must reach a random goal from state.
//! From a fixed seed, the trained deterministic policy reaches the goal in
//! at least 80% of 100 evaluation episodes after 4,000 updates, where the
//! untrained one succeeds in under 20%; in fp32 and with bf16 matrix
//! products alike (the mixed-precision switch must learn as well).

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use learner::nets::Precision;
use learner::nets::encoder::{EncoderSpec, ObsBatch};
use learner::replay::{Replay, ReplaySpec, sample_symmetric};
use learner::rlpd::{Rlpd, RlpdConfig};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use tch::{Device, Kind, Tensor};

const HORIZON: usize = 15;
const STEP: f32 = 0.15;
const SUCCESS_RADIUS: f32 = 0.1;

/// Position and goal in [-1, 1]^2; the action moves the mass by up to STEP
/// per axis; reward is minus the distance to the goal.
struct PointMass {
    pos: [f32; 2],
    goal: [f32; 2],
}

impl PointMass {
    fn reset(rng: &mut StdRng) -> Self {
        let mut p = || rng.random_range(-1.0f32..1.0);
        Self {
            pos: [p(), p()],
            goal: [p(), p()],
        }
    }

    fn obs(&self) -> [f32; 4] {
        [self.pos[0], self.pos[1], self.goal[0], self.goal[1]]
    }

    fn distance(&self) -> f32 {
        ((self.pos[0] - self.goal[0]).powi(2) + (self.pos[1] - self.goal[1]).powi(2)).sqrt()
    }

    fn step(&mut self, action: &[f32]) -> f32 {
        for (p, a) in self.pos.iter_mut().zip(action) {
            *p = (*p + STEP * a.clamp(-1.0, 1.0)).clamp(-1.0, 1.0);
        }
        -self.distance()
    }
}

fn act(agent: &Rlpd, obs: &[f32; 4], deterministic: bool) -> Vec<f32> {
    let batch = ObsBatch::vectors_only(Tensor::from_slice(obs).view([1, 4]));
    Vec::<f32>::try_from(
        agent
            .act(&batch, deterministic)
            .view([-1])
            .to_kind(Kind::Float),
    )
    .expect("action")
}

fn success_rate(agent: &Rlpd, episodes: usize, seed: u64) -> f64 {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut successes = 0;
    for _ in 0..episodes {
        let mut env = PointMass::reset(&mut rng);
        for _ in 0..HORIZON {
            let a = act(agent, &env.obs(), true);
            env.step(&a);
        }
        if env.distance() < SUCCESS_RADIUS {
            successes += 1;
        }
    }
    successes as f64 / episodes as f64
}

/// One test, both precisions in turn: libtorch's random stream is global to
/// the process, so parallel tests would make the fixed seed meaningless.
#[test]
fn rlpd_learns_to_reach_a_goal_from_state_in_fp32_and_bf16() {
    learns_with(Precision::Fp32);
    learns_with(Precision::Bf16);
}

fn learns_with(precision: Precision) {
    tch::set_num_threads(2);
    let spec = EncoderSpec {
        vector_dim: 4,
        vector_latent: 32,
        images: vec![],
        conv_channels: 32,
        image_latent: 50,
    };
    let config = RlpdConfig {
        batch_size: 128,
        utd: 2,
        hidden: vec![64, 64],
        critics: 4,
        min_q: 2,
        actor_lr: 1e-3,
        critic_lr: 1e-3,
        temp_lr: 1e-3,
        init_temperature: 0.1,
        target_entropy: -2.0,
        precision,
        ..RlpdConfig::default()
    };
    let mut agent = Rlpd::new(&spec, 2, config.clone(), Device::Cpu, 7).expect("agent");
    let untrained = success_rate(&agent, 100, 1_000);

    let mut rng = StdRng::seed_from_u64(11);
    let mut replay = Replay::new(ReplaySpec {
        capacity: 100_000,
        obs_dim: 4,
        action_dim: 2,
        layout: shm_schemas::FrameLayout::empty(),
        frame_stack: 1,
        min_episode_len: HORIZON,
    });
    let mut env = PointMass::reset(&mut rng);
    let mut t = 0;
    const RANDOM_STEPS: usize = 500;
    const UPDATES: usize = 4_000;
    for step in 0..RANDOM_STEPS + UPDATES {
        let obs = env.obs();
        let action: Vec<f32> = if step < RANDOM_STEPS {
            vec![rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]
        } else {
            act(&agent, &obs, false)
        };
        let reward = env.step(&action);
        // Time-limit ends are truncations, not terminal states.
        replay
            .push(&obs, &action, reward, &env.obs(), false)
            .expect("fits");
        t += 1;
        if t == HORIZON {
            env = PointMass::reset(&mut rng);
            t = 0;
        }
        if step >= RANDOM_STEPS {
            let n = (config.batch_size * config.utd) as usize;
            let batch =
                sample_symmetric(&replay, None, n, config.utd as usize, &mut rng, Device::Cpu)
                    .expect("data");
            agent.update(&batch).expect("update");
        }
    }
    let trained = success_rate(&agent, 100, 1_000);
    eprintln!(
        "{precision:?}: success untrained {untrained:.2}, trained {trained:.2} after {UPDATES} updates"
    );
    assert!(
        untrained < 0.2,
        "untrained policy already succeeds: {untrained}"
    );
    assert!(trained >= 0.8, "trained policy succeeds only {trained}");
}
