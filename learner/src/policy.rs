//! The actor network on its own: what the learner trains and publishes,
//! and what actors load for inference (same code, same variable names).

use tch::{Device, Kind, Tensor, nn};

use crate::nets::Precision;
use crate::nets::actor::TanhGaussianActor;
use crate::nets::encoder::{EncoderSpec, ObsBatch, ObsEncoder};

/// Why weights could not be serialised or loaded.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The bytes are not a safetensors file.
    #[error("weights are not valid safetensors: {0}")]
    Format(String),
    /// A variable of the network is missing from the weights.
    #[error("weights lack tensor {name:?}")]
    Missing {
        /// The variable.
        name: String,
    },
    /// A tensor's dtype or shape differs from the network's.
    #[error("tensor {name:?}: weights have {got}, the network needs {expected}")]
    Mismatch {
        /// The variable.
        name: String,
        /// What the network needs.
        expected: String,
        /// What the weights hold.
        got: String,
    },
}

/// Every variable of `vs` as safetensors bytes (fp32, CPU).
pub fn to_safetensors(vs: &nn::VarStore) -> Result<Vec<u8>, WeightsError> {
    let named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    crate::tensors::encode(&named).map_err(WeightsError::Format)
}

/// Loads safetensors bytes into every variable of `vs`, checking names,
/// dtypes and shapes first so a bad file changes nothing.
pub fn load_safetensors(vs: &nn::VarStore, bytes: &[u8]) -> Result<(), WeightsError> {
    let staged = crate::tensors::decode(bytes).map_err(WeightsError::Format)?;
    let variables = vs.variables();
    for (name, var) in &variables {
        let src = staged
            .get(name)
            .ok_or_else(|| WeightsError::Missing { name: name.clone() })?;
        if src.kind() != Kind::Float || src.size() != var.size() {
            return Err(WeightsError::Mismatch {
                name: name.clone(),
                expected: format!("Float {:?}", var.size()),
                got: format!("{:?} {:?}", src.kind(), src.size()),
            });
        }
    }
    tch::no_grad(|| {
        for (name, var) in &variables {
            if let Some(src) = staged.get(name) {
                var.shallow_clone().copy_(&src.to_device(var.device()));
            }
        }
    });
    Ok(())
}

/// Encoder plus tanh-Gaussian head, in one variable store.
#[derive(Debug)]
pub struct Policy {
    vs: nn::VarStore,
    encoder: ObsEncoder,
    actor: TanhGaussianActor,
    precision: Precision,
}

impl Policy {
    /// A freshly initialised policy.
    pub fn new(
        spec: &EncoderSpec,
        hidden: &[i64],
        action_dim: i64,
        precision: Precision,
        device: Device,
    ) -> Self {
        let vs = nn::VarStore::new(device);
        let encoder = ObsEncoder::new(&(vs.root() / "encoder"), spec);
        let actor = TanhGaussianActor::new(
            &(vs.root() / "actor"),
            encoder.latent_dim(),
            hidden,
            action_dim,
        );
        Self {
            vs,
            encoder,
            actor,
            precision,
        }
    }

    /// The variables.
    pub fn vars(&self) -> &nn::VarStore {
        &self.vs
    }

    /// The encoder.
    pub fn encoder(&self) -> &ObsEncoder {
        &self.encoder
    }

    /// The head.
    pub fn actor(&self) -> &TanhGaussianActor {
        &self.actor
    }

    /// Serialises the weights (what the learner publishes).
    pub fn weights(&self) -> Result<Vec<u8>, WeightsError> {
        to_safetensors(&self.vs)
    }

    /// Loads published weights.
    pub fn load_weights(&self, bytes: &[u8]) -> Result<(), WeightsError> {
        load_safetensors(&self.vs, bytes)
    }

    /// Actions for `obs`: sampled (training) or tanh of the mean (eval).
    pub fn act(&self, obs: &ObsBatch, deterministic: bool) -> Tensor {
        tch::no_grad(|| {
            let z = self.encoder.forward(obs, self.precision);
            if deterministic {
                self.actor.mode(&z, self.precision)
            } else {
                self.actor.sample(&z, self.precision).0
            }
        })
    }
}

/// The file name the learner writes the newest policy to, in its run folder.
pub use runfiles::POLICY_FILE;

/// The tensor in a saved policy file that holds its version.
const VERSION_TENSOR: &str = "policy_version";

impl Policy {
    /// Writes this policy and its `version` (the learner's update count) to
    /// `dir/policy.safetensors` in one file (the version as one more tensor,
    /// which loading ignores) with [`crate::atomic::write`], so a reader sees
    /// the old file or the new one, never a mixture. A
    /// `policy.json` beside it repeats the version for people.
    pub fn save_file(&self, dir: &std::path::Path, version: u64) -> std::io::Result<()> {
        let mut named: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        named.push((
            VERSION_TENSOR.to_owned(),
            Tensor::from_slice(&[version as i64]),
        ));
        let bytes = crate::tensors::encode(&named).map_err(std::io::Error::other)?;
        crate::atomic::write(&dir.join(POLICY_FILE), &bytes)?;
        crate::atomic::write(
            &dir.join(runfiles::POLICY_JSON_FILE),
            format!("{{\"version\": {version}, \"bytes\": {}}}\n", bytes.len()).as_bytes(),
        )
    }
}

/// The version stored in a policy file written by [`Policy::save_file`]
/// (None for weights without one, e.g. published bytes).
pub fn saved_version(bytes: &[u8]) -> Option<u64> {
    let tensors = crate::tensors::decode(bytes).ok()?;
    let v = tensors.get(VERSION_TENSOR)?.int64_value(&[0]);
    u64::try_from(v).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> EncoderSpec {
        EncoderSpec {
            vector_dim: 6,
            vector_latent: 16,
            images: vec![],
            conv_channels: 8,
            image_latent: 8,
        }
    }

    #[test]
    fn published_weights_reproduce_the_policy_elsewhere() {
        tch::manual_seed(1);
        let trained = Policy::new(&spec(), &[32, 32], 3, Precision::Fp32, Device::Cpu);
        tch::manual_seed(2);
        let fresh = Policy::new(&spec(), &[32, 32], 3, Precision::Fp32, Device::Cpu);
        let obs = ObsBatch::vectors_only(Tensor::randn([4, 6], (Kind::Float, Device::Cpu)));
        let a = trained.act(&obs, true);
        assert!((fresh.act(&obs, true) - &a).abs().max().double_value(&[]) > 1e-4);
        let bytes = trained.weights().expect("serialise");
        fresh.load_weights(&bytes).expect("load");
        assert_eq!(
            (fresh.act(&obs, true) - a).abs().max().double_value(&[]),
            0.0
        );
    }

    #[test]
    fn weights_of_another_network_are_refused_and_change_nothing() {
        let small = Policy::new(&spec(), &[32, 32], 3, Precision::Fp32, Device::Cpu);
        let big = Policy::new(&spec(), &[64, 64], 3, Precision::Fp32, Device::Cpu);
        let obs = ObsBatch::vectors_only(Tensor::ones([1, 6], (Kind::Float, Device::Cpu)));
        let before = small.act(&obs, true);
        let err = small
            .load_weights(&big.weights().expect("serialise"))
            .expect_err("shapes differ");
        assert!(matches!(err, WeightsError::Mismatch { .. }), "{err}");
        assert_eq!(
            (small.act(&obs, true) - before)
                .abs()
                .max()
                .double_value(&[]),
            0.0
        );
        let err = small.load_weights(b"not safetensors").expect_err("garbage");
        assert!(matches!(err, WeightsError::Format(_)), "{err}");
    }

    #[test]
    fn a_saved_policy_file_reproduces_the_policy_with_its_version() {
        let dir = std::env::temp_dir().join(format!("policy-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        tch::manual_seed(3);
        let trained = Policy::new(&spec(), &[32, 32], 3, Precision::Fp32, Device::Cpu);
        trained.save_file(&dir, 41).expect("save");
        // Saving again replaces the file whole.
        trained.save_file(&dir, 42).expect("save");
        let bytes = std::fs::read(dir.join(POLICY_FILE)).expect("read");
        assert_eq!(saved_version(&bytes), Some(42));
        assert_eq!(saved_version(&trained.weights().expect("bytes")), None);
        tch::manual_seed(4);
        let fresh = Policy::new(&spec(), &[32, 32], 3, Precision::Fp32, Device::Cpu);
        fresh.load_weights(&bytes).expect("load");
        let obs = ObsBatch::vectors_only(Tensor::randn([4, 6], (Kind::Float, Device::Cpu)));
        assert_eq!(
            (fresh.act(&obs, true) - trained.act(&obs, true))
                .abs()
                .max()
                .double_value(&[]),
            0.0
        );
        let leftovers: Vec<_> = std::fs::read_dir(&dir)
            .expect("list")
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
            .collect();
        assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
