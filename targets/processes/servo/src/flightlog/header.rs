//! The log's header (a Metadata record, first in the data section), the build id and the
//! core id.

use std::collections::BTreeMap;
use std::path::Path;

use firmware_core::category::KeypointSet;
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::Point3;
use shm_schemas::{MAX_KEYPOINTS, SCHEMA_VERSION};

use super::record::layout_text;
use super::LogError;
use crossvs_tick_record::{pose_from_array, pose_to_array, RECORD_SIZE};

/// Version of the log layout; bumped on any change of [`TickRecord`] or the header.
// 3: the core outputs carry the diagnostics (guidance, alignment uncertainty, the filtered
// error and its spread, the convergence threshold, the standoff distance and radius).
pub const FORMAT_VERSION: u32 = 3;
/// Metadata record name of the header.
pub const HEADER_NAME: &str = "crossvs.header";

/// The build that wrote a log: crate version and profile.
#[cfg(debug_assertions)]
pub const BUILD_ID: &str = concat!("crossvs-servo ", env!("CARGO_PKG_VERSION"), " debug");
/// The build that wrote a log: crate version and profile.
#[cfg(not(debug_assertions))]
pub const BUILD_ID: &str = concat!("crossvs-servo ", env!("CARGO_PKG_VERSION"), " release");

/// The log's header.
#[derive(Clone, Debug, PartialEq)]
pub struct LogHeader {
    /// [`FORMAT_VERSION`] of the writer.
    pub format_version: u32,
    /// `shm_schemas::SCHEMA_VERSION` of the writer.
    pub schema_version: u32,
    /// [`RECORD_SIZE`] of the writer.
    pub record_size: u32,
    /// [`BUILD_ID`] of the writer.
    pub build_id: String,
    /// `firmware_core::CORE_ID` of the writer: which core's code computed the outputs
    /// (empty in a log written before logs carried it).
    pub core_id: String,
    /// The config file's text.
    pub config_toml: String,
    /// Where the config file was.
    pub config_path: String,
    /// The resolved source model.
    pub source_model: KeypointSet,
    /// The resolved desired view (`source_from_camera`).
    pub desired_source_from_camera: Pose,
}

impl LogHeader {
    /// A header of this build for a config.
    pub fn new(
        config_toml: String,
        config_path: String,
        source_model: KeypointSet,
        desired_source_from_camera: Pose,
    ) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            schema_version: SCHEMA_VERSION,
            record_size: RECORD_SIZE as u32,
            build_id: BUILD_ID.to_string(),
            core_id: firmware_core::CORE_ID.to_string(),
            config_toml,
            config_path,
            source_model,
            desired_source_from_camera,
        }
    }

    pub(super) fn to_metadata(&self) -> BTreeMap<String, String> {
        let bits = |v: f64| format!("{:016x}", v.to_bits());
        let model_bits: Vec<serde_json::Value> = self
            .source_model
            .iter()
            .map(|p| match p {
                Some(p) => serde_json::json!([bits(p.x), bits(p.y), bits(p.z)]),
                None => serde_json::Value::Null,
            })
            .collect();
        let pose = pose_to_array(&self.desired_source_from_camera);
        let pose_bits: Vec<String> = pose.iter().map(|v| bits(*v)).collect();
        let readable: Vec<serde_json::Value> = self
            .source_model
            .iter()
            .map(|p| match p {
                Some(p) => serde_json::json!([p.x, p.y, p.z]),
                None => serde_json::Value::Null,
            })
            .collect();
        let mut m = BTreeMap::new();
        m.insert("format_version".into(), self.format_version.to_string());
        m.insert("schema_version".into(), self.schema_version.to_string());
        m.insert("record_size".into(), self.record_size.to_string());
        m.insert("build_id".into(), self.build_id.clone());
        m.insert("core_id".into(), self.core_id.clone());
        m.insert("config_toml".into(), self.config_toml.clone());
        m.insert("config_path".into(), self.config_path.clone());
        m.insert(
            "source_model_bits".into(),
            serde_json::Value::from(model_bits).to_string(),
        );
        m.insert(
            "source_model".into(),
            serde_json::Value::from(readable).to_string(),
        );
        m.insert(
            "desired_pose_bits".into(),
            serde_json::json!(pose_bits).to_string(),
        );
        m.insert(
            "desired_pose".into(),
            serde_json::json!(pose.to_vec()).to_string(),
        );
        m.insert("tick_layout".into(), layout_text());
        m
    }

    pub(super) fn from_metadata(
        m: &BTreeMap<String, String>,
        path: &Path,
    ) -> Result<Self, LogError> {
        let bad = |message: String| LogError::Format {
            path: path.to_path_buf(),
            message,
        };
        let get = |k: &str| m.get(k).ok_or_else(|| bad(format!("header has no `{k}`")));
        let num = |k: &str| -> Result<u32, LogError> {
            get(k)?
                .parse::<u32>()
                .map_err(|e| bad(format!("header `{k}`: {e}")))
        };
        let from_bits = |s: &serde_json::Value| -> Option<f64> {
            u64::from_str_radix(s.as_str()?, 16)
                .ok()
                .map(f64::from_bits)
        };
        let model: Vec<serde_json::Value> = serde_json::from_str(get("source_model_bits")?)
            .map_err(|e| bad(format!("header `source_model_bits`: {e}")))?;
        if model.len() != MAX_KEYPOINTS {
            return Err(bad("header `source_model_bits` has the wrong length".into()));
        }
        let mut source_model = firmware_core::category::EMPTY_KEYPOINT_SET;
        for (slot, v) in source_model.iter_mut().zip(model.iter()) {
            if v.is_null() {
                continue;
            }
            let a = v
                .as_array()
                .filter(|a| a.len() == 3)
                .ok_or_else(|| bad("header `source_model_bits`: bad entry".into()))?;
            let c: Option<Vec<f64>> = a.iter().map(from_bits).collect();
            let c = c.ok_or_else(|| bad("header `source_model_bits`: bad number".into()))?;
            *slot = Some(Point3::new(c[0], c[1], c[2]));
        }
        let pose: Vec<serde_json::Value> = serde_json::from_str(get("desired_pose_bits")?)
            .map_err(|e| bad(format!("header `desired_pose_bits`: {e}")))?;
        let pose: Option<Vec<f64>> = pose.iter().map(from_bits).collect();
        let pose = pose
            .filter(|p| p.len() == 7)
            .ok_or_else(|| bad("header `desired_pose_bits`: bad numbers".into()))?;
        let mut a = [0.0; 7];
        a.copy_from_slice(&pose);
        Ok(Self {
            format_version: num("format_version")?,
            schema_version: num("schema_version")?,
            record_size: num("record_size")?,
            build_id: get("build_id")?.clone(),
            // Optional: logs written before the key existed replay as from an unknown core.
            core_id: m.get("core_id").cloned().unwrap_or_default(),
            config_toml: get("config_toml")?.clone(),
            config_path: get("config_path")?.clone(),
            source_model,
            desired_source_from_camera: pose_from_array(&a),
        })
    }

    /// Rejects a header this build cannot replay exactly: another format version, message
    /// schema version or record size. A different build or core id is only reported (it may
    /// still replay exactly).
    pub fn check_compatible(&self, path: &Path) -> Result<(), LogError> {
        let bad = |message: String| LogError::Format {
            path: path.to_path_buf(),
            message,
        };
        if self.format_version != FORMAT_VERSION {
            return Err(bad(format!(
                "format version {}, this build reads {FORMAT_VERSION}",
                self.format_version
            )));
        }
        if self.schema_version != SCHEMA_VERSION {
            return Err(bad(format!(
                "message schema version {}, this build has {SCHEMA_VERSION}",
                self.schema_version
            )));
        }
        if self.record_size as usize != RECORD_SIZE {
            return Err(bad(format!(
                "record size {} bytes, this build writes {RECORD_SIZE}",
                self.record_size
            )));
        }
        Ok(())
    }

    /// The log's core id when it is not this build's core (`firmware_core::CORE_ID`):
    /// `"unknown"` for a log without one.
    pub fn other_core(&self) -> Option<&str> {
        match self.core_id.as_str() {
            id if id == firmware_core::CORE_ID => None,
            "" => Some("unknown"),
            id => Some(id),
        }
    }
}
