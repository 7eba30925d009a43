//! Named tensors as safetensors bytes (fp32 and int64), the one format of
//! published weights and checkpoints.

use std::collections::HashMap;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use tch::{Device, Kind, Tensor};

/// Serialises `named` (fp32 tensors stay fp32, integer ones become int64).
pub fn encode(named: &[(String, Tensor)]) -> Result<Vec<u8>, String> {
    let mut raw: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::with_capacity(named.len());
    for (name, t) in named {
        let t = t.to_device(Device::Cpu).contiguous();
        let shape: Vec<usize> = t.size().iter().map(|d| *d as usize).collect();
        let flat = t.flatten(0, -1);
        let (dtype, bytes) = match t.kind() {
            Kind::Int64 | Kind::Int | Kind::Int16 | Kind::Int8 | Kind::Uint8 | Kind::Bool => {
                let v =
                    Vec::<i64>::try_from(flat.to_kind(Kind::Int64)).map_err(|e| e.to_string())?;
                (Dtype::I64, v.iter().flat_map(|x| x.to_le_bytes()).collect())
            }
            _ => {
                let v =
                    Vec::<f32>::try_from(flat.to_kind(Kind::Float)).map_err(|e| e.to_string())?;
                (Dtype::F32, v.iter().flat_map(|x| x.to_le_bytes()).collect())
            }
        };
        raw.push((name.clone(), dtype, shape, bytes));
    }
    raw.sort_by(|a, b| a.0.cmp(&b.0));
    let views: Vec<(String, TensorView<'_>)> = raw
        .iter()
        .map(|(name, dtype, shape, bytes)| {
            TensorView::new(*dtype, shape.clone(), bytes)
                .map(|v| (name.clone(), v))
                .map_err(|e| e.to_string())
        })
        .collect::<Result<_, _>>()?;
    safetensors::tensor::serialize(views, &None).map_err(|e| e.to_string())
}

/// Parses what [`encode`] wrote.
pub fn decode(bytes: &[u8]) -> Result<HashMap<String, Tensor>, String> {
    let file = SafeTensors::deserialize(bytes).map_err(|e| e.to_string())?;
    let mut out = HashMap::new();
    for name in file.names() {
        let view = file.tensor(name).map_err(|e| e.to_string())?;
        let shape: Vec<i64> = view.shape().iter().map(|d| *d as i64).collect();
        let data = view.data();
        let t = match view.dtype() {
            Dtype::F32 => {
                let v: Vec<f32> = data
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect();
                Tensor::from_slice(&v)
            }
            Dtype::I64 => {
                let v: Vec<i64> = data
                    .chunks_exact(8)
                    .map(|c| {
                        let mut a = [0u8; 8];
                        a.copy_from_slice(c);
                        i64::from_le_bytes(a)
                    })
                    .collect();
                Tensor::from_slice(&v)
            }
            other => return Err(format!("tensor {name:?} has unsupported dtype {other:?}")),
        };
        out.insert(name.clone(), t.view(shape.as_slice()));
    }
    Ok(out)
}
