//! Checkpoints: safetensors weights plus metadata, written atomically.
//!
//! A checkpoint is a directory `RUN_DIR/checkpoint/` holding:
//! - `weights.safetensors`: the global network, one F32 tensor per [`crate::nn::Layout`]
//!   entry, under the layout's names (`dense0.kernel`, …, `lstm.kernel`, `policy.bias`, …);
//!   the safetensors header metadata has `format = ganglion-weights/1` and `net = <kind>`;
//! - `optimizer.safetensors`: the optimizer's moments `m.<name>` and `v.<name>`;
//! - `state.safetensors`: any other float state the trainer needs to continue exactly
//!   (the replay pools), under names the trainer chooses;
//! - `meta.json`: counters, optimizer step, RNG states, the preset, and whatever else the
//!   trainer puts in its metadata (JSON object).
//!
//! Writing: everything goes into `checkpoint.tmp/`, which is then renamed over
//! `checkpoint/` (the previous one is first moved to `checkpoint.old/` and deleted after);
//! a crash at any moment leaves either the old or the new checkpoint complete. Loading
//! falls back to `checkpoint.old/` if `checkpoint/` is missing.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, ensure, Context};
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use super::a3c::OptimizerState;
use crate::nn::Layout;

/// Format tag in the weights file's header.
pub(crate) const WEIGHTS_FORMAT: &str = "ganglion-weights/1";

/// A named f32 tensor.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedTensor {
    /// Name.
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Row-major data.
    pub data: Vec<f32>,
}

/// Everything a checkpoint holds, in memory.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    /// Network kind (e.g. `hexapod-leg`, `joint729`, `factored`).
    pub net: String,
    /// The weights' layout.
    pub layout: Layout,
    /// Flat weights.
    pub params: Vec<f32>,
    /// Optimizer moments and step.
    pub optimizer: OptimizerState,
    /// Other float state (replay pools).
    pub state: Vec<NamedTensor>,
    /// Metadata (a JSON object).
    pub meta: serde_json::Value,
}

fn to_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn from_bytes(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fn write_tensors(
    path: &Path,
    tensors: &[(String, Vec<usize>, Vec<u8>)],
    info: HashMap<String, String>,
) -> anyhow::Result<()> {
    let views = tensors
        .iter()
        .map(|(n, s, b)| Ok((n.clone(), TensorView::new(Dtype::F32, s.clone(), b)?)))
        .collect::<anyhow::Result<Vec<_>>>()?;
    safetensors::serialize_to_file(views, &Some(info), path)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

fn read_tensors(path: &Path) -> anyhow::Result<(Vec<NamedTensor>, HashMap<String, String>)> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let (_, md) = SafeTensors::read_metadata(&bytes)?;
    let info = md.metadata().clone().unwrap_or_default();
    let st = SafeTensors::deserialize(&bytes)?;
    let mut out = Vec::new();
    for (name, view) in st.tensors() {
        ensure!(
            view.dtype() == Dtype::F32,
            "{}: tensor {name} is not F32",
            path.display()
        );
        out.push(NamedTensor {
            name,
            shape: view.shape().to_vec(),
            data: from_bytes(view.data()),
        });
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok((out, info))
}

fn layout_tensors(
    layout: &Layout,
    flat: &[f32],
    prefix: &str,
) -> Vec<(String, Vec<usize>, Vec<u8>)> {
    layout
        .specs()
        .iter()
        .map(|s| {
            (
                format!("{prefix}{}", s.name),
                s.shape.clone(),
                to_bytes(&flat[s.range()]),
            )
        })
        .collect()
}

/// Writes `ckpt` as `dir/checkpoint/`, atomically.
pub fn save(dir: &Path, ckpt: &Checkpoint) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    let tmp = dir.join("checkpoint.tmp");
    let fin = dir.join("checkpoint");
    let old = dir.join("checkpoint.old");
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)?;
    }
    std::fs::create_dir_all(&tmp)?;
    let info = HashMap::from([
        ("format".to_string(), WEIGHTS_FORMAT.to_string()),
        ("net".to_string(), ckpt.net.clone()),
    ]);
    write_tensors(
        &tmp.join("weights.safetensors"),
        &layout_tensors(&ckpt.layout, &ckpt.params, ""),
        info,
    )?;
    let mut opt = layout_tensors(&ckpt.layout, &ckpt.optimizer.m, "m.");
    opt.extend(layout_tensors(&ckpt.layout, &ckpt.optimizer.v, "v."));
    let info = HashMap::from([("t".to_string(), ckpt.optimizer.t.to_string())]);
    write_tensors(&tmp.join("optimizer.safetensors"), &opt, info)?;
    let state: Vec<_> = ckpt
        .state
        .iter()
        .map(|t| (t.name.clone(), t.shape.clone(), to_bytes(&t.data)))
        .collect();
    write_tensors(&tmp.join("state.safetensors"), &state, HashMap::new())?;
    std::fs::write(
        tmp.join("meta.json"),
        serde_json::to_vec_pretty(&ckpt.meta)?,
    )?;
    // fsync the files before the renames make them live.
    for f in [
        "weights.safetensors",
        "optimizer.safetensors",
        "state.safetensors",
        "meta.json",
    ] {
        std::fs::File::open(tmp.join(f))?.sync_all()?;
    }
    if old.exists() {
        std::fs::remove_dir_all(&old)?;
    }
    if fin.exists() {
        std::fs::rename(&fin, &old)?;
    }
    std::fs::rename(&tmp, &fin)?;
    if old.exists() {
        std::fs::remove_dir_all(&old)?;
    }
    Ok(())
}

/// The checkpoint directory to read in `dir` (a run dir or a checkpoint dir itself).
pub fn locate(dir: &Path) -> anyhow::Result<PathBuf> {
    if dir.join("weights.safetensors").exists() {
        return Ok(dir.to_path_buf());
    }
    for c in ["checkpoint", "checkpoint.old"] {
        let p = dir.join(c);
        if p.join("meta.json").exists() {
            return Ok(p);
        }
    }
    Err(anyhow!("no checkpoint in {}", dir.display()))
}

/// Reads only the weights of the checkpoint in `dir`: (net kind, tensors in name order).
pub fn load_weights(dir: &Path) -> anyhow::Result<(String, Vec<NamedTensor>)> {
    let c = locate(dir)?;
    let (t, info) = read_tensors(&c.join("weights.safetensors"))?;
    ensure!(
        info.get("format").map(String::as_str) == Some(WEIGHTS_FORMAT),
        "not a ganglion weights file"
    );
    Ok((info.get("net").cloned().unwrap_or_default(), t))
}

/// Fills `flat` (laid out by `layout`) from named tensors; every layout entry must be present
/// with its shape.
pub fn fill_flat(
    layout: &Layout,
    tensors: &[NamedTensor],
    prefix: &str,
    flat: &mut [f32],
) -> anyhow::Result<()> {
    ensure!(flat.len() == layout.len(), "buffer size mismatch");
    for s in layout.specs() {
        let name = format!("{prefix}{}", s.name);
        let t = tensors
            .iter()
            .find(|t| t.name == name)
            .ok_or_else(|| anyhow!("tensor {name} missing"))?;
        ensure!(
            t.shape == s.shape,
            "tensor {name}: shape {:?}, network wants {:?}",
            t.shape,
            s.shape
        );
        flat[s.range()].copy_from_slice(&t.data);
    }
    Ok(())
}

/// Reads the checkpoint in `dir` for a network of layout `layout`.
pub fn load(dir: &Path, layout: &Layout) -> anyhow::Result<Checkpoint> {
    let c = locate(dir)?;
    let (net, weights) = load_weights(&c)?;
    let mut params = vec![0.0; layout.len()];
    fill_flat(layout, &weights, "", &mut params)?;
    let (opt, info) = read_tensors(&c.join("optimizer.safetensors"))?;
    let mut m = vec![0.0; layout.len()];
    let mut v = vec![0.0; layout.len()];
    fill_flat(layout, &opt, "m.", &mut m)?;
    fill_flat(layout, &opt, "v.", &mut v)?;
    let t = info
        .get("t")
        .ok_or_else(|| anyhow!("optimizer step missing"))?
        .parse()?;
    let (state, _) = read_tensors(&c.join("state.safetensors"))?;
    let meta = serde_json::from_slice(&std::fs::read(c.join("meta.json"))?)?;
    Ok(Checkpoint {
        net,
        layout: layout.clone(),
        params,
        optimizer: OptimizerState { m, v, t },
        state,
        meta,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_exact_and_replaces_atomically() {
        let dir = std::env::temp_dir().join(format!("ganglion-ckpt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut layout = Layout::new();
        layout.push("a.kernel", &[2, 3]);
        layout.push("a.bias", &[3]);
        let params: Vec<f32> = (0..9)
            .map(|i| (i as f32).sin() * 1e-3 + f32::MIN_POSITIVE)
            .collect();
        let mut ck = Checkpoint {
            net: "test".into(),
            layout: layout.clone(),
            params: params.clone(),
            optimizer: OptimizerState {
                m: vec![0.5; 9],
                v: vec![1e-30; 9],
                t: 17,
            },
            state: vec![NamedTensor {
                name: "pool.0.0.obs".into(),
                shape: vec![2],
                data: vec![1.0, -2.5],
            }],
            meta: serde_json::json!({"episode": 3, "rng": [1u64, u64::MAX]}),
        };
        save(&dir, &ck).unwrap();
        let back = load(&dir, &layout).unwrap();
        assert_eq!(back, ck);
        ck.params[0] = 42.0;
        save(&dir, &ck).unwrap();
        assert_eq!(load(&dir, &layout).unwrap().params[0], 42.0);
        assert!(!dir.join("checkpoint.tmp").exists() && !dir.join("checkpoint.old").exists());
        // A checkpoint for a different network is refused.
        let mut other = Layout::new();
        other.push("a.kernel", &[3, 3]);
        assert!(load(&dir, &other).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
