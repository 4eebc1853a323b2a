//! Model files: the networks as safetensors with everything `eval` needs in
//! the metadata (variant, sizes, action ranges, observation scaling, config
//! hash), so that a model runs without its config.

use std::collections::HashMap;

use candle_core::DType;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};

use crate::config::PolicyKind;
use crate::error::AgentError;
use crate::networks::{Init, Net, NetShape};
use crate::policy::Policy;
use walker::WalkerConfig;
use walker::{ActionRanges, ObsScaling, Variant};

/// The format tag in every model file's metadata.
pub const MODEL_FORMAT: &str = "biped-a3c/model/1";

/// What a model file says about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelMeta {
    /// Always [`MODEL_FORMAT`].
    pub format: String,
    /// State/action variant.
    pub variant: Variant,
    /// Network sizes.
    pub shape: NetShape,
    /// σ floor.
    pub sigma_min: f64,
    /// Action ranges.
    pub ranges: ActionRanges,
    /// Observation scaling.
    pub obs: ObsScaling,
    /// `T_s` at an episode start.
    pub nominal_step_time: f64,
    /// Hash of the run's resolved config.
    pub config_hash: String,
    /// The walker the model was trained on: hip model, parameters, ranges.
    /// Files from before the servo model have none and are spring models.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub walker: Option<WalkerConfig>,
    /// The actor's distribution; files from before the squashed policy have
    /// none and are the paper's Gaussian.
    #[serde(default = "paper_gaussian")]
    pub policy: PolicyKind,
}

fn paper_gaussian() -> PolicyKind {
    PolicyKind::Gaussian
}

impl ModelMeta {
    /// The robot the model runs on: the one it was trained on, or for a file
    /// without that entry the spring model with the file's action ranges.
    pub fn walker(&self) -> WalkerConfig {
        self.walker.clone().unwrap_or_else(|| WalkerConfig {
            vp: self.ranges.vp,
            vk: self.ranges.vk,
            sa: Some(self.ranges.sa),
            ..WalkerConfig::spring()
        })
    }
}

fn file_err(msg: impl Into<String>) -> AgentError {
    AgentError::File(msg.into())
}

/// Encodes a policy as safetensors bytes (f32 tensors named as in
/// [`crate::networks`]).
pub fn encode(policy: &Policy, config_hash: &str) -> Result<Vec<u8>, AgentError> {
    let meta = ModelMeta {
        format: MODEL_FORMAT.into(),
        variant: policy.variant,
        shape: policy.net.shape().clone(),
        sigma_min: policy.net.sigma_min(),
        ranges: policy.ranges,
        obs: policy.obs,
        nominal_step_time: policy.nominal_step_time,
        config_hash: config_hash.into(),
        walker: Some(policy.walker.clone()),
        policy: policy.net.policy(),
    };
    let flat = policy.net.weights()?;
    let bytes: Vec<u8> = flat.iter().flat_map(|x| x.to_le_bytes()).collect();
    let mut views = Vec::new();
    let mut off = 0;
    for (name, dims) in meta.shape.params() {
        let n: usize = dims.iter().product();
        let view = TensorView::new(Dtype::F32, dims, &bytes[off * 4..(off + n) * 4])
            .map_err(|e| file_err(format!("cannot build tensor {name}: {e}")))?;
        views.push((name, view));
        off += n;
    }
    let mut info = HashMap::new();
    info.insert(
        "biped".to_string(),
        serde_json::to_string(&meta).map_err(|e| file_err(e.to_string()))?,
    );
    safetensors::serialize(views, Some(info))
        .map_err(|e| file_err(format!("cannot encode model: {e}")))
}

/// Decodes a model file; anything that does not fit is an error that says
/// what.
pub fn decode(bytes: &[u8]) -> Result<(Policy, ModelMeta), AgentError> {
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| file_err(format!("not a safetensors file: {e}")))?;
    let (_, header) = SafeTensors::read_metadata(bytes)
        .map_err(|e| file_err(format!("not a safetensors file: {e}")))?;
    let meta = read_meta(&header)?;
    let walker = check_meta(&meta)?;
    let flat = read_weights(&st, &meta, bytes.len())?;
    let init = Init {
        seed: 0,
        mu_scale: 1.0,
        sigma_init: meta.sigma_min + 1.0,
        sigma_min: meta.sigma_min,
        policy: meta.policy,
    };
    let net = Net::new(meta.shape.clone(), init, DType::F32)?;
    net.set_weights(&flat)
        .map_err(|e| file_err(format!("bad weights: {e}")))?;
    let policy = Policy::from_parts(
        net,
        meta.variant,
        meta.obs,
        meta.ranges,
        meta.nominal_step_time,
        walker,
    );
    Ok((policy, meta))
}

/// The `biped` metadata of a model file's header, of this format.
fn read_meta(header: &safetensors::tensor::Metadata) -> Result<ModelMeta, AgentError> {
    let json = header
        .metadata()
        .as_ref()
        .and_then(|m| m.get("biped"))
        .ok_or_else(|| file_err("no `biped` metadata: not a biped-a3c model file"))?;
    let meta: ModelMeta =
        serde_json::from_str(json).map_err(|e| file_err(format!("bad `biped` metadata: {e}")))?;
    if meta.format != MODEL_FORMAT {
        return Err(file_err(format!(
            "model format `{}` is not `{MODEL_FORMAT}`",
            meta.format
        )));
    }
    if meta.shape.obs_dim != meta.variant.obs_dim() || meta.shape.act_dim != meta.variant.act_dim()
    {
        return Err(file_err(format!(
            "metadata says variant {} but sizes obs {} act {}",
            meta.variant.as_str(),
            meta.shape.obs_dim,
            meta.shape.act_dim
        )));
    }
    Ok(meta)
}

/// The metadata's sizes agree with its variant and its walker is valid;
/// returns that walker.
fn check_meta(meta: &ModelMeta) -> Result<WalkerConfig, AgentError> {
    let walker = meta.walker();
    walker
        .validate()
        .map_err(|e| file_err(format!("bad walker in the metadata: {e}")))?;
    if meta.shape.hidden.is_empty() || meta.shape.hidden.iter().any(|&h| h == 0 || h > 65536) {
        return Err(file_err(format!(
            "bad hidden sizes {:?}",
            meta.shape.hidden
        )));
    }
    // bounded before anything is allocated: the tensors must be in the file
    if meta.shape.hidden.len() > 16 {
        return Err(file_err(format!(
            "{} hidden layers: at most 16",
            meta.shape.hidden.len()
        )));
    }
    Ok(walker)
}

/// The weights of the tensors `meta`'s shape names, flat, each checked
/// (dtype, shape); the count is bounded by the file's `len` before
/// anything is allocated.
fn read_weights(
    st: &SafeTensors<'_>,
    meta: &ModelMeta,
    len: usize,
) -> Result<Vec<f32>, AgentError> {
    let n = meta.shape.len();
    if n > crate::config::MAX_PARAMS || n.saturating_mul(4) > len {
        return Err(file_err(format!(
            "the metadata claims {n} parameters ({} bytes), but the file has {} bytes",
            n.saturating_mul(4),
            len
        )));
    }
    let mut flat = Vec::with_capacity(n);
    for (name, dims) in meta.shape.params() {
        let t = st
            .tensor(&name)
            .map_err(|_| file_err(format!("tensor `{name}` is missing")))?;
        if t.dtype() != Dtype::F32 {
            return Err(file_err(format!(
                "tensor `{name}` is {:?}, expected F32",
                t.dtype()
            )));
        }
        if t.shape() != dims.as_slice() {
            return Err(file_err(format!(
                "tensor `{name}` has shape {:?}, expected {:?}",
                t.shape(),
                dims
            )));
        }
        flat.extend(
            t.data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])),
        );
    }
    Ok(flat)
}
