//! A table policy: one action per cell of a grid of `θ̇`, for the servo
//! robot with a fixed strike angle, whose step starts at `θ = −α/2` so that
//! `θ̇` alone is its state. `biped optimum` writes the optimal controller
//! in this form; `biped eval` walks it like a network's model.
//!
//! The file is safetensors, like a network's model, with the format tag
//! [`TABLE_FORMAT`] in its `biped` metadata, and two f64 tensors `vp` and
//! `vk` (one entry per cell). A `θ̇` below the grid takes the first cell's
//! action, one above it the last's.

use std::collections::HashMap;

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};
use walker::{Action, StepStart, WalkerConfig};

use crate::error::AgentError;

/// The format tag in every table policy's metadata.
pub const TABLE_FORMAT: &str = "biped-a3c/table/1";

/// Most cells a file may claim (bounded before anything is allocated).
pub const MAX_CELLS: usize = 1 << 20;

/// What a table policy's file says about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableMeta {
    /// Always [`TABLE_FORMAT`].
    pub format: String,
    /// The robot the table is made for (without disturbances).
    pub walker: WalkerConfig,
    /// The grid's lower end (rad/s).
    pub lo: f64,
    /// The grid's upper end (rad/s).
    pub hi: f64,
    /// Number of cells.
    pub cells: usize,
    /// What made it, e.g. `biped optimum --disturbance heavy`.
    pub note: String,
}

/// One action per cell of a uniform grid of `θ̇` on `[lo, hi)`.
#[derive(Debug, Clone, PartialEq)]
pub struct TablePolicy {
    /// The robot (without disturbances).
    pub walker: WalkerConfig,
    /// The grid's lower end (rad/s).
    pub lo: f64,
    /// The grid's upper end (rad/s).
    pub hi: f64,
    /// `V_p` per cell (m/s).
    pub vp: Vec<f64>,
    /// `V_k` per cell (rad/s).
    pub vk: Vec<f64>,
    /// What made it.
    pub note: String,
}

fn file_err(msg: impl Into<String>) -> AgentError {
    AgentError::File(msg.into())
}

impl TablePolicy {
    /// The cell of `θ̇` (clamped onto the grid).
    pub fn cell(&self, theta_dot: f64) -> usize {
        let n = self.vp.len();
        let x = (theta_dot - self.lo) / (self.hi - self.lo) * n as f64;
        if x.is_nan() || x < 0.0 {
            0
        } else {
            (x as usize).min(n - 1)
        }
    }

    /// The action at a step start: the cell's `(V_p, V_k)`, striking at `α`.
    pub fn action(&self, s: StepStart) -> Action {
        let i = self.cell(s.theta_dot);
        Action {
            vp: self.vp[i],
            vk: self.vk[i],
            sa: self.walker.sa_absent(),
        }
    }

    /// Checks the table against its robot: a servo walker, a grid with
    /// `lo < hi`, as many `V_k` as `V_p`, every action inside the ranges.
    pub fn check(&self) -> Result<(), AgentError> {
        self.walker
            .validate()
            .map_err(|e| file_err(format!("bad walker in the table: {e}")))?;
        if self.walker.hip != walker::Hip::Servo {
            return Err(file_err(
                "a table policy is for the servo robot (walker.hip = \"servo\")",
            ));
        }
        if !(self.lo.is_finite() && self.hi.is_finite() && self.lo < self.hi) {
            return Err(file_err(format!(
                "the grid must have finite ends lo < hi, got [{}, {}]",
                self.lo, self.hi
            )));
        }
        let n = self.vp.len();
        if n == 0 || n > MAX_CELLS || self.vk.len() != n {
            return Err(file_err(format!(
                "the table has {n} V_p and {} V_k: it needs 1 to {MAX_CELLS} of each, as many of one as of the other",
                self.vk.len()
            )));
        }
        for (i, (&vp, &vk)) in self.vp.iter().zip(&self.vk).enumerate() {
            if !self.walker.vp.contains(vp) || !self.walker.vk.contains(vk) {
                return Err(file_err(format!(
                    "cell {i}: action (V_p {vp}, V_k {vk}) is outside the walker's ranges"
                )));
            }
        }
        Ok(())
    }

    /// The file's bytes.
    pub fn encode(&self) -> Result<Vec<u8>, AgentError> {
        self.check()?;
        let meta = TableMeta {
            format: TABLE_FORMAT.into(),
            walker: self.walker.clone(),
            lo: self.lo,
            hi: self.hi,
            cells: self.vp.len(),
            note: self.note.clone(),
        };
        let vp: Vec<u8> = self.vp.iter().flat_map(|x| x.to_le_bytes()).collect();
        let vk: Vec<u8> = self.vk.iter().flat_map(|x| x.to_le_bytes()).collect();
        let n = self.vp.len();
        let views = [("vp", &vp), ("vk", &vk)]
            .into_iter()
            .map(|(name, b)| {
                TensorView::new(Dtype::F64, vec![n], b)
                    .map(|v| (name, v))
                    .map_err(|e| file_err(format!("cannot build tensor {name}: {e}")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let mut info = HashMap::new();
        info.insert(
            "biped".to_string(),
            serde_json::to_string(&meta).map_err(|e| file_err(e.to_string()))?,
        );
        safetensors::serialize(views, Some(info))
            .map_err(|e| file_err(format!("cannot encode the table: {e}")))
    }

    /// Decodes a table policy; anything that does not fit is an error that
    /// says what.
    pub fn decode(bytes: &[u8]) -> Result<Self, AgentError> {
        let meta = table_meta(bytes)?
            .ok_or_else(|| file_err(format!("not a table policy (`{TABLE_FORMAT}`)")))?;
        if meta.cells == 0 || meta.cells > MAX_CELLS || meta.cells.saturating_mul(16) > bytes.len()
        {
            return Err(file_err(format!(
                "the metadata claims {} cells, but the file has {} bytes",
                meta.cells,
                bytes.len()
            )));
        }
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| file_err(format!("not a safetensors file: {e}")))?;
        let read = |name: &str| -> Result<Vec<f64>, AgentError> {
            let t = st
                .tensor(name)
                .map_err(|_| file_err(format!("tensor `{name}` is missing")))?;
            if t.dtype() != Dtype::F64 || t.shape() != [meta.cells] {
                return Err(file_err(format!(
                    "tensor `{name}` is {:?} {:?}, expected F64 [{}]",
                    t.dtype(),
                    t.shape(),
                    meta.cells
                )));
            }
            Ok(t.data()
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                .collect())
        };
        let table = Self {
            vp: read("vp")?,
            vk: read("vk")?,
            walker: meta.walker,
            lo: meta.lo,
            hi: meta.hi,
            note: meta.note,
        };
        table.check()?;
        Ok(table)
    }
}

/// The table metadata of a safetensors file, or `None` when the file is
/// safetensors but not a table policy (a network's model, say).
pub fn table_meta(bytes: &[u8]) -> Result<Option<TableMeta>, AgentError> {
    let (_, header) = SafeTensors::read_metadata(bytes)
        .map_err(|e| file_err(format!("not a safetensors file: {e}")))?;
    let Some(json) = header.metadata().as_ref().and_then(|m| m.get("biped")) else {
        return Ok(None);
    };
    #[derive(Deserialize)]
    struct Tag {
        format: String,
    }
    match serde_json::from_str::<Tag>(json) {
        Ok(t) if t.format == TABLE_FORMAT => serde_json::from_str(json)
            .map(Some)
            .map_err(|e| file_err(format!("bad `biped` metadata of a table policy: {e}"))),
        _ => Ok(None),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> TablePolicy {
        TablePolicy {
            walker: WalkerConfig::default(),
            lo: 0.0,
            hi: 4.0,
            vp: vec![0.1, 0.2, 0.3, 0.4],
            vk: vec![1.0, 2.0, 3.0, 4.0],
            note: "test".into(),
        }
    }

    #[test]
    fn a_table_round_trips_and_acts_by_cell() {
        let t = table();
        let back = TablePolicy::decode(&t.encode().unwrap()).unwrap();
        assert_eq!(back, t);
        let at = |thd| {
            t.action(StepStart {
                theta: -0.26,
                theta_dot: thd,
            })
        };
        assert_eq!((at(0.5).vp, at(0.5).vk), (0.1, 1.0));
        assert_eq!((at(1.0).vp, at(1.0).vk), (0.2, 2.0), "a cell is [lo, hi)");
        assert_eq!(at(3.99).vk, 4.0);
        assert_eq!((at(-3.0).vk, at(9.0).vk, at(f64::NAN).vk), (1.0, 4.0, 1.0));
        assert_eq!(at(2.0).sa, WalkerConfig::default().alpha);
    }

    #[test]
    fn a_bad_table_is_refused_with_what_is_wrong() {
        let mut t = table();
        t.vp[2] = 5.0;
        let e = t.encode().unwrap_err().to_string();
        assert!(e.contains("cell 2") && e.contains("outside"), "{e}");
        let mut bytes = table().encode().unwrap();
        // a network's model is not a table
        assert!(table_meta(b"garbage").is_err());
        let n = bytes.len();
        bytes.truncate(n - 8);
        assert!(TablePolicy::decode(&bytes).is_err());
        let spring = TablePolicy {
            walker: WalkerConfig::spring(),
            ..table()
        };
        assert!(spring.encode().unwrap_err().to_string().contains("servo"));
    }
}
