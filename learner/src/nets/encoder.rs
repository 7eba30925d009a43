//! Observation encoders: one conv encoder per image source (4 layers 3x3,
//! stride 2, 32 channels, then linear to 50, LayerNorm, tanh) and a 1-layer
//! dense encoding of the vector observation; latents are concatenated.

use tch::{Device, Kind, Tensor, nn};

use super::{Dense, LayerNorm, Precision};
use crate::fused::{self, FusedOpError};

/// One image source as the encoder sees it: channels (colour x stacked
/// frames) and a square size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageSpec {
    /// Channels after stacking (3 x frame stack for RGB).
    pub channels: i64,
    /// Square side in pixels.
    pub size: i64,
}

/// Sizes of an [`ObsEncoder`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EncoderSpec {
    /// Vector observation length.
    pub vector_dim: i64,
    /// Width of the vector encoding.
    pub vector_latent: i64,
    /// Image sources, in observation order.
    pub images: Vec<ImageSpec>,
    /// Conv channels.
    pub conv_channels: i64,
    /// Latent per image source.
    pub image_latent: i64,
}

impl EncoderSpec {
    /// Width of the concatenated latent.
    pub fn latent_dim(&self) -> i64 {
        self.vector_latent + self.image_latent * self.images.len() as i64
    }
}

/// A batch of observations: vectors `[B, V]` and per source uint8 or float
/// images `[B, C, H, W]` (uint8 in 0..=255).
#[derive(Debug)]
pub struct ObsBatch {
    /// `[B, V]`, fp32.
    pub vectors: Tensor,
    /// One `[B, C, H, W]` tensor per image source.
    pub images: Vec<Tensor>,
}

impl ObsBatch {
    /// A batch without images.
    pub fn vectors_only(vectors: Tensor) -> Self {
        Self {
            vectors,
            images: Vec::new(),
        }
    }

    /// Rows `index` of every tensor.
    pub fn select(&self, index: &Tensor) -> Self {
        Self {
            vectors: self.vectors.index_select(0, index),
            images: self
                .images
                .iter()
                .map(|i| i.index_select(0, index))
                .collect(),
        }
    }
}

/// The conv encoder of one image source.
#[derive(Debug)]
pub struct ConvEncoder {
    convs: Vec<(Tensor, Tensor)>,
    project: Dense,
    norm: LayerNorm,
}

impl ConvEncoder {
    /// 4 conv layers 3x3 stride 2 of `channels`, then `latent` features.
    pub fn new(path: &nn::Path, spec: ImageSpec, channels: i64, latent: i64) -> Self {
        let mut convs = Vec::with_capacity(4);
        let mut in_c = spec.channels;
        let mut side = spec.size;
        for i in 0..4 {
            let p = path / format!("conv{i}");
            let bound = 1.0 / ((in_c * 9) as f64).sqrt();
            convs.push((
                p.uniform("weight", &[channels, in_c, 3, 3], -bound, bound),
                p.uniform("bias", &[channels], -bound, bound),
            ));
            in_c = channels;
            side = (side - 3) / 2 + 1;
        }
        let flat = channels * side.max(1) * side.max(1);
        Self {
            convs,
            project: Dense::new(&(path / "project"), flat, latent),
            norm: LayerNorm::new(&(path / "norm"), latent),
        }
    }

    /// `[B, C, H, W]` (uint8 or float in 0..=255) -> `[B, latent]`.
    pub fn forward(&self, images: &Tensor, precision: Precision) -> Tensor {
        let scaled = images.to_kind(Kind::Float) / 255.0 - 0.5;
        let h = match precision {
            Precision::Fp32 => self.convs.iter().fold(scaled, |h, (w, b)| {
                h.conv2d(w, Some(b), [2, 2], [0, 0], [1, 1], 1).relu_()
            }),
            // bf16 through the whole conv stack, in channels-last layout
            // (what oneDNN's AMX kernels take): the pixel64 benchmark's
            // update went from 620 to 433 ms against converting back to
            // fp32 after each layer in the default layout.
            Precision::Bf16 => {
                let h = channels_last(&scaled.to_kind(Kind::BFloat16));
                self.convs
                    .iter()
                    .fold(h, |h, (w, b)| {
                        h.conv2d(
                            &w.to_kind(Kind::BFloat16),
                            Some(&b.to_kind(Kind::BFloat16)),
                            [2, 2],
                            [0, 0],
                            [1, 1],
                            1,
                        )
                        .relu_()
                    })
                    .to_kind(Kind::Float)
            }
        };
        let flat = h.flatten(1, -1);
        self.norm
            .forward(&self.project.forward(&flat, precision))
            .tanh()
    }
}

/// `[B, C, H, W]` with channels-last strides (the same logical tensor).
fn channels_last(x: &Tensor) -> Tensor {
    x.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

/// Vector encoding plus one conv encoder per image source.
#[derive(Debug)]
pub struct ObsEncoder {
    vector: Dense,
    vector_norm: LayerNorm,
    images: Vec<ConvEncoder>,
    latent_dim: i64,
}

impl ObsEncoder {
    /// An encoder of `spec` under `path`.
    pub fn new(path: &nn::Path, spec: &EncoderSpec) -> Self {
        Self {
            vector: Dense::new(&(path / "vector"), spec.vector_dim, spec.vector_latent),
            vector_norm: LayerNorm::new(&(path / "vector_norm"), spec.vector_latent),
            images: spec
                .images
                .iter()
                .enumerate()
                .map(|(i, s)| {
                    ConvEncoder::new(
                        &(path / format!("image{i}")),
                        *s,
                        spec.conv_channels,
                        spec.image_latent,
                    )
                })
                .collect(),
            latent_dim: spec.latent_dim(),
        }
    }

    /// Width of the output latent.
    pub fn latent_dim(&self) -> i64 {
        self.latent_dim
    }

    /// The concatenated latent `[B, latent_dim]`.
    pub fn forward(&self, obs: &ObsBatch, precision: Precision) -> Tensor {
        let mut parts = Vec::with_capacity(1 + self.images.len());
        parts.push(
            self.vector_norm
                .forward(&self.vector.forward(&obs.vectors, precision))
                .tanh(),
        );
        for (encoder, images) in self.images.iter().zip(&obs.images) {
            parts.push(encoder.forward(images, precision));
        }
        Tensor::cat(&parts, -1)
    }
}

/// DrQ's random shift: replicate-pad by `pad` pixels and crop back at a
/// random offset per sample, i.e. an integer translation of up to `pad`
/// pixels with edge pixels repeated. The images are the sampled batch's,
/// not the networks': anything but `[B, C, H, W]` is refused, not a panic.
pub fn random_shift(images: &Tensor, pad: i64) -> Result<Tensor, FusedOpError> {
    let b = image_batch(images)?;
    let shifts = Tensor::randint_low(-pad, pad + 1, [b, 2], (Kind::Int64, images.device()));
    shift_by(images, &shifts)
}

/// `images` moved by `shifts` (`[B, 2]`, `(dx, dy)` per sample), edges
/// repeated: row copies on the CPU ([`fused::shift_images`]), libtorch's
/// nearest grid sampler elsewhere (the same shapes are refused on both).
pub fn shift_by(images: &Tensor, shifts: &Tensor) -> Result<Tensor, FusedOpError> {
    if images.device() == Device::Cpu {
        return fused::shift_images(images, shifts);
    }
    let b = image_batch(images)?;
    if shifts.size() != [b, 2] {
        return Err(FusedOpError {
            op: "shift_images",
            message: format!("shifts must be [{b}, 2], got {:?}", shifts.size()),
        });
    }
    Ok(grid_shift(images, shifts))
}

/// The batch size of `images`, which must be `[B, C, H, W]`.
fn image_batch(images: &Tensor) -> Result<i64, FusedOpError> {
    match images.size()[..] {
        [b, _, _, _] => Ok(b),
        _ => Err(FusedOpError {
            op: "shift_images",
            message: format!("images must be [B, C, H, W], got {:?}", images.size()),
        }),
    }
}

/// [`shift_by`] with the grid sampler (any device).
fn grid_shift(images: &Tensor, shifts: &Tensor) -> Tensor {
    let size = images.size();
    let (b, h, w) = (size[0], size[2], size[3]);
    let device = images.device();
    let float = images.to_kind(Kind::Float);
    // Base sampling grid at pixel centres (align_corners = false).
    let ys = (Tensor::arange(h, (Kind::Float, device)) * 2.0 + 1.0) / h as f64 - 1.0;
    let xs = (Tensor::arange(w, (Kind::Float, device)) * 2.0 + 1.0) / w as f64 - 1.0;
    let grid_y = ys.view([1, h, 1, 1]).expand([b, h, w, 1], false);
    let grid_x = xs.view([1, 1, w, 1]).expand([b, h, w, 1], false);
    let shift = shifts.to_kind(Kind::Float).view([b, 1, 1, 2]);
    let scale = Tensor::from_slice(&[2.0 / w as f32, 2.0 / h as f32])
        .to_device(device)
        .view([1, 1, 1, 2]);
    let grid = Tensor::cat(&[grid_x, grid_y], -1) + shift * scale;
    // Nearest sampling with border padding reproduces replicate padding exactly.
    let shifted = float.grid_sampler(&grid, 1, 1, false);
    shifted.to_kind(images.kind())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_shift_keeps_shape_and_moves_at_most_pad() {
        tch::manual_seed(5);
        // A horizontal ramp: the shift is readable from any interior pixel.
        let ramp = Tensor::arange(32, (Kind::Float, Device::Cpu))
            .view([1, 1, 1, 32])
            .expand([16, 3, 32, 32], false)
            .contiguous();
        let shifted = random_shift(&ramp, 4).unwrap();
        assert_eq!(shifted.size(), vec![16, 3, 32, 32]);
        let mut seen_nonzero = false;
        for i in 0..16 {
            let dx = shifted.double_value(&[i, 0, 16, 16]) - 16.0;
            assert!(dx.abs() <= 4.0, "sample {i} moved {dx} px");
            assert_eq!(dx, dx.round(), "shifts are whole pixels");
            seen_nonzero |= dx != 0.0;
            // Edges repeat the border pixel: values stay within the image's range.
            let row = shifted.get(i).get(0).get(16);
            assert!(row.min().double_value(&[]) >= 0.0);
            assert!(row.max().double_value(&[]) <= 31.0);
        }
        assert!(seen_nonzero, "16 samples should not all stay put");
    }

    #[test]
    fn the_bf16_conv_encoder_stays_close_to_fp32() {
        tch::manual_seed(7);
        let vs = nn::VarStore::new(Device::Cpu);
        let spec = ImageSpec {
            channels: 9,
            size: 64,
        };
        let encoder = ConvEncoder::new(&vs.root(), spec, 32, 50);
        let images = Tensor::randint(256, [8, 9, 64, 64], (Kind::Uint8, Device::Cpu));
        let a = encoder.forward(&images, Precision::Fp32);
        let b = encoder.forward(&images, Precision::Bf16);
        assert_eq!(b.kind(), Kind::Float);
        assert_eq!(a.size(), b.size());
        // tanh outputs in [-1, 1]; bf16 keeps about 3 significant digits.
        let diff = (&a - &b).abs().max().double_value(&[]);
        assert!(diff < 0.05, "bf16 drifted by {diff}");
        // The bf16 path trains: gradients reach every conv weight.
        let grads = Tensor::run_backward(
            &[b.square().sum(Kind::Float)],
            &encoder.convs.iter().map(|(w, _)| w).collect::<Vec<_>>(),
            false,
            false,
        );
        assert!(
            grads
                .iter()
                .all(|g| g.defined() && g.abs().sum(Kind::Float).double_value(&[]) > 0.0)
        );
    }

    #[test]
    fn the_cpu_shift_equals_the_grid_sampler() {
        tch::manual_seed(6);
        for kind in [Kind::Uint8, Kind::Float] {
            // One sample per shift within the pad: all 81 of them.
            let images =
                Tensor::randint(256, [81, 9, 20, 24], (Kind::Uint8, Device::Cpu)).to_kind(kind);
            let pairs: Vec<i64> = (-4..=4)
                .flat_map(|dx| (-4..=4).flat_map(move |dy| [dx, dy]))
                .collect();
            let shifts = Tensor::from_slice(&pairs).view([81, 2]);
            let fast = shift_by(&images, &shifts).unwrap();
            let grid = grid_shift(&images, &shifts);
            assert_eq!(fast.kind(), kind);
            assert!(fast.equal(&grid), "{kind:?}: the two shifts differ");
        }
    }

    #[test]
    fn a_batch_that_is_not_images_is_refused_not_a_panic() {
        let flat = Tensor::zeros([4, 32], (Kind::Uint8, Device::Cpu));
        let err = random_shift(&flat, 4).unwrap_err();
        assert_eq!(err.op, "shift_images");
        assert!(err.message.contains("[B, C, H, W]"), "{err}");
        let images = Tensor::zeros([4, 3, 8, 8], (Kind::Uint8, Device::Cpu));
        let shifts = Tensor::zeros([3, 2], (Kind::Int64, Device::Cpu));
        let err = shift_by(&images, &shifts).unwrap_err();
        assert!(err.message.contains("[4, 2]"), "{err}");
    }

    #[test]
    fn uint8_images_stay_uint8_and_encoders_produce_the_latent() {
        let images = Tensor::ones([2, 9, 64, 64], (Kind::Uint8, Device::Cpu)) * 200;
        let shifted = random_shift(&images, 4).unwrap();
        assert_eq!(shifted.kind(), Kind::Uint8);
        let vs = nn::VarStore::new(Device::Cpu);
        let spec = EncoderSpec {
            vector_dim: 10,
            vector_latent: 32,
            images: vec![ImageSpec {
                channels: 9,
                size: 64,
            }],
            conv_channels: 32,
            image_latent: 50,
        };
        let encoder = ObsEncoder::new(&vs.root(), &spec);
        let obs = ObsBatch {
            vectors: Tensor::zeros([2, 10], (Kind::Float, Device::Cpu)),
            images: vec![shifted],
        };
        let z = encoder.forward(&obs, Precision::Fp32);
        assert_eq!(z.size(), vec![2, 82]);
        assert_eq!(encoder.latent_dim(), 82);
    }
}
