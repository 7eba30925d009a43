//! Detection + segmentation backends behind one trait, chosen in
//! `[reward] backend`:
//! - `colour`: the classical colour segmenter for the simulated playpen
//!   (sees only pixels);
//! - `torchscript`: a text-prompted detector and a box-prompted mask model
//!   exported to TorchScript (EfficientSAM-style), run through tch; only
//!   with the crate's `torchscript` feature (on by default), which links
//!   libtorch;
//! - `remote`: forwards `Segment` to another reward server's gRPC endpoint
//!   with a deadline (the paper ran segmentation on a remote A100).
//!
//! Every call runs under `backend_timeout_ms`; a backend that does not
//! answer in time is UNAVAILABLE, named, and never replaced by a guess.
//!
//! The TorchScript contract:
//! - detector: `forward(image: Tensor[1, 3, H, W] float32 RGB in 0..1,
//!   prompt: str) -> (boxes: Tensor[N, 4] float (x0, y0, x1, y1) pixels,
//!   exclusive upper bounds, scores: Tensor[N] in 0..1)`;
//! - mask model: `forward(image: Tensor[1, 3, H, W], box: Tensor[1, 4])
//!   -> logits: Tensor[H, W], [1, H, W] or [1, 1, H, W]`; a pixel is in
//!   the mask where its logit is > 0. Only boxes scoring at least the
//!   prompt's threshold are given to the mask model.

use std::collections::BTreeMap;
#[cfg(feature = "torchscript")]
use std::path::{Path, PathBuf};
use std::sync::Arc;
#[cfg(feature = "torchscript")]
use std::sync::Mutex;
use std::time::Duration;

use crate::colour::{ColourModel, Detection, segment};

/// An RGB image handed to a backend.
#[derive(Debug, Clone)]
pub struct Image {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Row-major RGB, 3 bytes a pixel.
    pub rgb: Arc<[u8]>,
}

/// Why a backend gave no detections.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BackendError {
    /// The backend failed or did not answer in time.
    #[error("{backend}: {reason}")]
    Unavailable {
        /// Which backend (kind and where).
        backend: String,
        /// What happened.
        reason: String,
    },
    /// The backend does not know the prompt.
    #[error("prompt {}: {reason}", protocol::quote(.prompt))]
    UnknownPrompt {
        /// The prompt.
        prompt: String,
        /// What the backend knows.
        reason: String,
    },
    /// The image cannot be used.
    #[error("{field}: {reason}")]
    InvalidInput {
        /// The field.
        field: String,
        /// What is wrong.
        reason: String,
    },
}

/// A text-prompted detector + segmenter.
#[tonic::async_trait]
pub trait Segmenter: Send + Sync + std::fmt::Debug {
    /// Its kind and where it runs, for messages.
    fn name(&self) -> String;

    /// Boxes, scores and masks of `prompt` in `image`; boxes scoring below
    /// `threshold` may come without masks.
    async fn segment(
        &self,
        image: Image,
        prompt: &str,
        threshold: f64,
    ) -> Result<Vec<Detection>, BackendError>;
}

/// Backend jobs (one image each) that run at once in the process; the
/// rest wait their turn within their own deadline. Memory and CPU for
/// segmentation are then bounded by this many images, however many
/// requests arrive.
pub const MAX_BACKEND_JOBS: usize = 2;

static JOBS: tokio::sync::Semaphore = tokio::sync::Semaphore::const_new(MAX_BACKEND_JOBS);

/// Runs blocking backend work on tokio's blocking pool under a deadline:
/// the wait for a turn counts, the work is given the deadline to stop at,
/// and its turn is held until it has really stopped.
async fn blocking<T: Send + 'static>(
    backend: String,
    timeout: Duration,
    work: impl FnOnce(std::time::Instant) -> Result<T, BackendError> + Send + 'static,
) -> Result<T, BackendError> {
    let late = || BackendError::Unavailable {
        backend: backend.clone(),
        reason: format!("no answer within the {} ms deadline", timeout.as_millis()),
    };
    let until = tokio::time::Instant::now() + timeout;
    let turn = match tokio::time::timeout_at(until, JOBS.acquire()).await {
        Err(_) => return Err(late()),
        Ok(turn) => turn.map_err(|e| BackendError::Unavailable {
            backend: backend.clone(),
            reason: e.to_string(),
        })?,
    };
    let task = tokio::task::spawn_blocking(move || {
        let _turn = turn;
        work(until.into_std())
    });
    match tokio::time::timeout_at(until, task).await {
        Err(_) => Err(late()),
        Ok(Err(join)) => Err(BackendError::Unavailable {
            backend,
            reason: format!("the backend task failed: {join}"),
        }),
        Ok(Ok(result)) => result,
    }
}

/// The colour segmenter: one HSV model per prompt.
#[derive(Debug, Clone)]
pub struct ColourBackend {
    models: BTreeMap<String, ColourModel>,
    min_area_px: usize,
    timeout: Duration,
}

impl ColourBackend {
    /// A backend with `models` keyed by prompt.
    pub fn new(
        models: BTreeMap<String, ColourModel>,
        min_area_px: usize,
        timeout: Duration,
    ) -> Self {
        Self {
            models,
            min_area_px,
            timeout,
        }
    }
}

#[tonic::async_trait]
impl Segmenter for ColourBackend {
    fn name(&self) -> String {
        "colour backend".to_owned()
    }

    async fn segment(
        &self,
        image: Image,
        prompt: &str,
        _threshold: f64,
    ) -> Result<Vec<Detection>, BackendError> {
        let model = *self
            .models
            .get(prompt)
            .ok_or_else(|| BackendError::UnknownPrompt {
                prompt: prompt.to_owned(),
                reason: format!(
                    "the colour backend has models for: {}",
                    self.models.keys().cloned().collect::<Vec<_>>().join(", ")
                ),
            })?;
        let min_area = self.min_area_px;
        let name = self.name();
        blocking(self.name(), self.timeout, move |until| {
            segment(
                &image.rgb,
                image.width,
                image.height,
                &model,
                min_area,
                Some(until),
            )
            .map_err(|e| match e {
                crate::colour::SegmentError::Late => BackendError::Unavailable {
                    backend: name,
                    reason: e.to_string(),
                },
                e => BackendError::InvalidInput {
                    field: "frame.rgb".into(),
                    reason: e.to_string(),
                },
            })
        })
        .await
    }
}

/// A TorchScript detector and mask model.
#[cfg(feature = "torchscript")]
#[derive(Debug)]
pub struct TorchScriptBackend {
    detector_path: PathBuf,
    detector: Arc<Mutex<tch::CModule>>,
    masker: Arc<Mutex<tch::CModule>>,
    timeout: Duration,
}

#[cfg(feature = "torchscript")]
impl TorchScriptBackend {
    /// Loads both models (on the CPU).
    pub fn load(detector: &Path, masker: &Path, timeout: Duration) -> Result<Self, BackendError> {
        let load = |p: &Path| {
            tch::CModule::load(p).map_err(|e| BackendError::Unavailable {
                backend: format!("torchscript backend ({})", p.display()),
                reason: format!("cannot load the model: {e}"),
            })
        };
        Ok(Self {
            detector_path: detector.to_owned(),
            detector: Arc::new(Mutex::new(load(detector)?)),
            masker: Arc::new(Mutex::new(load(masker)?)),
            timeout,
        })
    }
}

#[cfg(feature = "torchscript")]
fn run_torchscript(
    backend: &str,
    detector: &Mutex<tch::CModule>,
    masker: &Mutex<tch::CModule>,
    image: &Image,
    prompt: &str,
    threshold: f64,
) -> Result<Vec<Detection>, BackendError> {
    use tch::{IValue, Kind, Tensor};
    let fail = |reason: String| BackendError::Unavailable {
        backend: backend.to_owned(),
        reason,
    };
    let (w, h) = (image.width, image.height);
    if w == 0 || h == 0 || image.rgb.len() != w * h * 3 {
        return Err(BackendError::InvalidInput {
            field: "frame.rgb".into(),
            reason: format!("{} bytes for a {w}x{h} RGB image", image.rgb.len()),
        });
    }
    let _no_grad = tch::no_grad_guard();
    let pixels = Tensor::from_slice(&image.rgb)
        .view([h as i64, w as i64, 3])
        .permute([2, 0, 1])
        .unsqueeze(0)
        .to_kind(Kind::Float)
        / 255.0;
    let out = detector
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .forward_is(&[
            IValue::Tensor(pixels.shallow_clone()),
            IValue::String(prompt.to_owned()),
        ])
        .map_err(|e| fail(format!("the detector failed: {e}")))?;
    let (boxes, scores) = match out {
        IValue::Tuple(mut v) if v.len() == 2 => match (v.remove(0), v.remove(0)) {
            (IValue::Tensor(b), IValue::Tensor(s)) => (b, s),
            _ => {
                return Err(fail(
                    "the detector must return (boxes, scores) tensors".into(),
                ));
            }
        },
        other => {
            return Err(fail(format!(
                "the detector must return a (boxes, scores) tuple, not {other:?}"
            )));
        }
    };
    let n = scores.size().first().copied().unwrap_or(-1);
    if boxes.size() != [n, 4] || scores.size() != [n] {
        return Err(fail(format!(
            "the detector returned boxes of shape {:?} and scores of shape {:?}; the contract is \
             [N, 4] and [N]",
            boxes.size(),
            scores.size()
        )));
    }
    let boxes: Vec<f32> = Vec::try_from(boxes.to_kind(Kind::Float).flatten(0, -1))
        .map_err(|e| fail(format!("unreadable boxes: {e}")))?;
    let scores: Vec<f32> = Vec::try_from(scores.to_kind(Kind::Float))
        .map_err(|e| fail(format!("unreadable scores: {e}")))?;
    let mut detections = Vec::new();
    for (k, score) in scores.iter().enumerate() {
        let b = &boxes[k * 4..k * 4 + 4];
        if !score.is_finite() || b.iter().any(|v| !v.is_finite()) {
            return Err(fail(format!("detection {k} has a non-finite box or score")));
        }
        let clamp_x = |v: f32| (v.round().max(0.0) as usize).min(w);
        let clamp_y = |v: f32| (v.round().max(0.0) as usize).min(h);
        let bbox = (clamp_x(b[0]), clamp_y(b[1]), clamp_x(b[2]), clamp_y(b[3]));
        if bbox.2 <= bbox.0 || bbox.3 <= bbox.1 {
            continue;
        }
        let score = f64::from(*score);
        if score < threshold {
            detections.push(Detection {
                bbox,
                score,
                area: 0,
                mask: Vec::new(),
            });
            continue;
        }
        let prompt_box = Tensor::from_slice(b).view([1, 4]);
        let logits = masker
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .forward_ts(&[pixels.shallow_clone(), prompt_box])
            .map_err(|e| fail(format!("the mask model failed: {e}")))?;
        let dims = logits.size();
        let leading_ones = dims.len() >= 2 && dims[..dims.len() - 2].iter().all(|d| *d == 1);
        if !leading_ones || dims[dims.len() - 2..] != [h as i64, w as i64] {
            return Err(fail(format!(
                "the mask model returned shape {:?}; the contract is [H, W] = [{h}, {w}] (with \
                 leading ones allowed)",
                logits.size()
            )));
        }
        let mask: Vec<bool> = Vec::<f32>::try_from(logits.to_kind(Kind::Float).flatten(0, -1))
            .map_err(|e| fail(format!("unreadable mask: {e}")))?
            .into_iter()
            .map(|l| l > 0.0)
            .collect();
        let area = mask.iter().filter(|m| **m).count();
        detections.push(Detection {
            bbox,
            score,
            area,
            mask,
        });
    }
    Ok(detections)
}

#[cfg(feature = "torchscript")]
#[tonic::async_trait]
impl Segmenter for TorchScriptBackend {
    fn name(&self) -> String {
        format!("torchscript backend ({})", self.detector_path.display())
    }

    async fn segment(
        &self,
        image: Image,
        prompt: &str,
        threshold: f64,
    ) -> Result<Vec<Detection>, BackendError> {
        let (detector, masker) = (self.detector.clone(), self.masker.clone());
        let prompt = prompt.to_owned();
        let name = self.name();
        blocking(self.name(), self.timeout, move |until| {
            // A job whose turn came too late is not started.
            if std::time::Instant::now() > until {
                return Err(BackendError::Unavailable {
                    backend: name,
                    reason: "the deadline passed before its turn".into(),
                });
            }
            run_torchscript(&name, &detector, &masker, &image, &prompt, threshold)
        })
        .await
    }
}

/// Another reward server's `Segment`, under a deadline.
#[derive(Debug, Clone)]
pub struct RemoteBackend {
    addr: String,
    client: protocol::reward::RewardClient,
    timeout: Duration,
}

impl RemoteBackend {
    /// A backend forwarding to `addr` (`host:port`, or `https://host:port`);
    /// with `ca_pem` it speaks TLS and trusts that CA. Connects lazily.
    pub fn new(
        addr: &str,
        timeout: Duration,
        token: Option<String>,
        ca_pem: Option<Vec<u8>>,
    ) -> Result<Self, BackendError> {
        let fail = |reason: String| BackendError::Unavailable {
            backend: format!("remote backend at {addr}"),
            reason,
        };
        let bearer = match token {
            Some(t) => protocol::auth::Bearer::token(&t)
                .map_err(|_| fail("the token is not a valid header value".into()))?,
            None => protocol::auth::Bearer::none(),
        };
        let access = protocol::auth::ClientAccess { bearer, ca_pem };
        let channel = access
            .endpoint(addr)
            .map_err(|e| fail(e.to_string()))?
            .connect_timeout(timeout)
            .connect_lazy();
        Ok(Self {
            addr: addr.to_owned(),
            client: protocol::reward::client(channel, &access.bearer),
            timeout,
        })
    }
}

#[tonic::async_trait]
impl Segmenter for RemoteBackend {
    fn name(&self) -> String {
        format!("remote backend at {}", self.addr)
    }

    async fn segment(
        &self,
        image: Image,
        prompt: &str,
        _threshold: f64,
    ) -> Result<Vec<Detection>, BackendError> {
        let unavailable = |reason: String| BackendError::Unavailable {
            backend: self.name(),
            reason,
        };
        let mut request = tonic::Request::new(protocol::pb::reward::SegmentRequest {
            frame: Some(protocol::pb::reward::RgbdImage {
                width: image.width as u32,
                height: image.height as u32,
                rgb: image.rgb.to_vec(),
                ..Default::default()
            }),
            prompt: prompt.to_owned(),
        });
        request.set_timeout(self.timeout);
        let mut client = self.client.clone();
        let reply = match tokio::time::timeout(self.timeout, client.segment(request)).await {
            Err(_) => {
                return Err(unavailable(format!(
                    "no answer within the {} ms deadline",
                    self.timeout.as_millis()
                )));
            }
            Ok(Err(status))
                if matches!(
                    status.code(),
                    tonic::Code::Cancelled | tonic::Code::DeadlineExceeded
                ) =>
            {
                return Err(unavailable(format!(
                    "no answer within the {} ms deadline ({})",
                    self.timeout.as_millis(),
                    status.message()
                )));
            }
            Ok(Err(status)) if status.code() == tonic::Code::InvalidArgument => {
                return Err(BackendError::InvalidInput {
                    field: "frame".into(),
                    reason: format!("the remote refused it: {}", status.message()),
                });
            }
            Ok(Err(status)) => {
                return Err(unavailable(format!(
                    "{:?}: {}",
                    status.code(),
                    status.message()
                )));
            }
            Ok(Ok(reply)) => reply.into_inner(),
        };
        let n = image.width * image.height;
        let mut detections = Vec::new();
        for (k, d) in reply.detections.into_iter().enumerate() {
            let b = d.r#box.unwrap_or_default();
            if !d.mask.is_empty() && d.mask.len() != n {
                return Err(unavailable(format!(
                    "detection {k}'s mask has {} pixels, the image {n}",
                    d.mask.len()
                )));
            }
            let mask: Vec<bool> = d.mask.iter().map(|m| *m != 0).collect();
            detections.push(Detection {
                bbox: (b.x0 as usize, b.y0 as usize, b.x1 as usize, b.y1 as usize),
                score: d.score,
                area: mask.iter().filter(|m| **m).count(),
                mask,
            });
        }
        Ok(detections)
    }
}
