//! What a model's file says about it, read without ONNX Runtime or OpenCV: the sidecar
//! JSON, the `metadata_props` entries and the declared tensor shapes, checked against the
//! keypoint model's contract ([`describe_keypoint_model`]) and the detector's class names
//! ([`car_class_from_names`]). [`crate::keypoint::KeypointModel::load`] and
//! [`crate::detector::Detector::load`] hand these functions what the session reports, so
//! the parsing of untrusted model files is testable (and fuzzed) on its own.

use std::collections::HashMap;

use serde::Deserialize;
use shm_schemas::MAX_KEYPOINTS;

use firmware_core::category::CAR_KEYPOINT_NAMES;

/// The keypoint model's contract, in words (error messages).
pub const KEYPOINT_CONTRACT: &str =
    "stacked-hourglass keypoint (input 1x3xHxW float, output 1xKxhxw float)";

/// Default crop margin around the car box (25 % padding, as in the hourglass papers).
pub const DEFAULT_CROP_MARGIN: f64 = 1.25;

/// Largest input width or height a keypoint model may declare or be described with,
/// pixels: the input buffer (`3 * W * H` floats) is allocated when the model loads, so a
/// description must not be able to ask for gigabytes (4096 x 4096: 192 MiB).
pub const MAX_INPUT_SIDE: u32 = 4096;

/// Everything needed to feed the model and read its output.
#[derive(Clone, Debug, PartialEq)]
pub struct KeypointModelSpec {
    /// Name of the input tensor.
    pub input_name: String,
    /// Input width `W`, pixels.
    pub input_width: u32,
    /// Input height `H`, pixels.
    pub input_height: u32,
    /// Name of the heatmap output.
    pub output_name: String,
    /// Heatmap width `w`, cells.
    pub heatmap_width: u32,
    /// Heatmap height `h`, cells.
    pub heatmap_height: u32,
    /// Keypoints `K` (at most [`MAX_KEYPOINTS`]).
    pub num_keypoints: usize,
    /// Per-channel mean (R, G, B) subtracted after scaling to `[0, 1]`.
    pub mean: [f32; 3],
    /// Per-channel standard deviation (R, G, B) divided by after subtracting the mean.
    pub std: [f32; 3],
    /// Crop region size relative to the car box.
    pub crop_margin: f64,
    /// Keypoint names, `num_keypoints` of them (`kp0`, `kp1`, ... when not described).
    pub names: Vec<String>,
}

/// The sidecar JSON (`model.json` or `model.onnx.json`; every field optional).
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sidecar {
    keypoint_names: Option<Vec<String>>,
    input_mean: Option<[f32; 3]>,
    input_std: Option<[f32; 3]>,
    crop_margin: Option<f64>,
    heatmap_output: Option<String>,
    input_width: Option<u32>,
    input_height: Option<u32>,
    heatmap_width: Option<u32>,
    heatmap_height: Option<u32>,
}

impl Sidecar {
    /// Parses a sidecar JSON text.
    pub fn parse(text: &str) -> Result<Self, serde_json::Error> {
        serde_json::from_str(text)
    }
}

/// A tensor's element type and shape as the model declares them.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorShape {
    /// True for `float32` elements.
    pub float32: bool,
    /// The element type, in words (error messages).
    pub element_type: String,
    /// Dimensions; zero or negative is dynamic.
    pub dims: Vec<i64>,
}

/// A model input or output as the model declares it.
#[derive(Clone, Debug, PartialEq)]
pub struct DeclaredTensor {
    /// Its name.
    pub name: String,
    /// Its element type and shape; `None` when the value is not a tensor.
    pub shape: Option<TensorShape>,
}

/// Why a model's description does not fit the contract.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DescriptionError {
    /// The model's inputs or outputs do not follow the contract.
    #[error("does not fit the {contract} contract: {problem}")]
    Contract {
        /// The contract, in words.
        contract: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// The heatmap count is not the car category's keypoint count.
    #[error("outputs {found} heatmaps, the car category has {expected} keypoints")]
    KeypointCount {
        /// Heatmaps the model outputs.
        found: usize,
        /// Keypoints of the car category.
        expected: usize,
    },
    /// The `keypoint_names` are not the car category's, in order.
    #[error("names keypoint {index} {found:?}, the car category's is {expected:?}")]
    KeypointNames {
        /// First position (0-based) where the names differ.
        index: usize,
        /// The model's name there.
        found: String,
        /// The category's name there.
        expected: &'static str,
    },
    /// A sidecar JSON or metadata entry is malformed.
    #[error("description is invalid: {problem}")]
    Description {
        /// What is wrong.
        problem: String,
    },
}

/// Parses `"a,b,c"` into three finite floats.
pub fn parse_triple(s: &str) -> Option<[f32; 3]> {
    let v: Vec<f32> = s
        .split(',')
        .map(|p| p.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .ok()?;
    (v.len() == 3 && v.iter().all(|x| x.is_finite())).then(|| [v[0], v[1], v[2]])
}

/// Resolves a dimension from the model (`declared`, zero or negative when dynamic) and a
/// description (`described`): they must agree when both are known.
pub fn resolve_dim(
    contract: &'static str,
    what: &str,
    declared: i64,
    described: Option<u32>,
) -> Result<u32, DescriptionError> {
    let contract_err = |problem: String| DescriptionError::Contract { contract, problem };
    match (declared, described) {
        (d, Some(s)) if d > 0 && d != s as i64 => Err(contract_err(format!(
            "{what} is {d} in the model but {s} in its description"
        ))),
        (d, _) if d > 0 => {
            u32::try_from(d).map_err(|_| contract_err(format!("{what} {d} is too large")))
        }
        (_, Some(s)) if s > 0 => Ok(s),
        _ => Err(contract_err(format!(
            "{what} is dynamic in the model and not given in its metadata or sidecar JSON"
        ))),
    }
}

/// Checks that a keypoint model's outputs are the car category's keypoints: as many as
/// `firmware_core::category::CAR_KEYPOINT_NAMES`, named the same, in the same order.
pub fn check_car_names(names: &[String]) -> Result<(), DescriptionError> {
    if names.len() != CAR_KEYPOINT_NAMES.len() {
        return Err(DescriptionError::KeypointCount {
            found: names.len(),
            expected: CAR_KEYPOINT_NAMES.len(),
        });
    }
    match names
        .iter()
        .zip(CAR_KEYPOINT_NAMES.iter())
        .position(|(n, e)| n != e)
    {
        Some(index) => Err(DescriptionError::KeypointNames {
            index,
            found: names[index].clone(),
            expected: CAR_KEYPOINT_NAMES[index],
        }),
        None => Ok(()),
    }
}

/// Finds `car` in Ultralytics' `names` metadata (`{0: 'person', 1: 'bicycle', 2: 'car'}`).
pub fn car_class_from_names(names: &str) -> Option<usize> {
    names
        .trim_matches(|c| c == '{' || c == '}')
        .split(',')
        .filter_map(|entry| {
            let (idx, name) = entry.split_once(':')?;
            let name = name.trim().trim_matches(|c| c == '\'' || c == '"');
            (name == "car")
                .then(|| idx.trim().parse::<usize>().ok())
                .flatten()
        })
        .next()
}

/// The keypoint model's spec from its declared tensors, its metadata and its sidecar (the
/// sidecar wins over metadata), with the index of the heatmap output: named by
/// `heatmap_output`, else the last one (the last hourglass stack).
pub fn describe_keypoint_model(
    sidecar: &Sidecar,
    meta: &HashMap<String, String>,
    inputs: &[DeclaredTensor],
    outputs: &[DeclaredTensor],
) -> Result<(KeypointModelSpec, usize), DescriptionError> {
    let contract_err = |problem: String| DescriptionError::Contract {
        contract: KEYPOINT_CONTRACT,
        problem,
    };
    let desc_err = |problem: String| DescriptionError::Description { problem };

    // Input.
    let [input] = inputs else {
        return Err(contract_err(format!("{} inputs, expected 1", inputs.len())));
    };
    let shape = input
        .shape
        .as_ref()
        .ok_or_else(|| contract_err("the input is not a tensor".into()))?;
    if !shape.float32 {
        return Err(contract_err(format!(
            "input element type {}, expected float32",
            shape.element_type
        )));
    }
    let dims = &shape.dims;
    if dims.len() != 4 || (dims[0] > 0 && dims[0] != 1) || dims[1] != 3 {
        return Err(contract_err(format!(
            "input shape {dims:?}, expected [1, 3, H, W]"
        )));
    }
    let meta_u32 = |key: &str| meta.get(key).and_then(|v| v.trim().parse::<u32>().ok());
    let input_height = resolve_dim(
        KEYPOINT_CONTRACT,
        "input height",
        dims[2],
        sidecar.input_height.or_else(|| meta_u32("input_height")),
    )?;
    let input_width = resolve_dim(
        KEYPOINT_CONTRACT,
        "input width",
        dims[3],
        sidecar.input_width.or_else(|| meta_u32("input_width")),
    )?;

    if input_width > MAX_INPUT_SIDE || input_height > MAX_INPUT_SIDE {
        return Err(contract_err(format!(
            "input {input_width}x{input_height} is larger than {MAX_INPUT_SIDE}x{MAX_INPUT_SIDE}"
        )));
    }

    // Output: named, or the last one.
    let wanted = sidecar
        .heatmap_output
        .clone()
        .or_else(|| meta.get("heatmap_output").cloned());
    let output_index = match &wanted {
        Some(name) => outputs
            .iter()
            .position(|o| &o.name == name)
            .ok_or_else(|| {
                contract_err(format!(
                    "no output named {name:?} (outputs: {:?})",
                    outputs.iter().map(|o| o.name.as_str()).collect::<Vec<_>>()
                ))
            })?,
        None => outputs
            .len()
            .checked_sub(1)
            .ok_or_else(|| contract_err("the model has no output".into()))?,
    };
    let output = &outputs[output_index];
    let output_name = output.name.clone();
    let shape = output
        .shape
        .as_ref()
        .ok_or_else(|| contract_err(format!("output {output_name:?} is not a tensor")))?;
    if !shape.float32 {
        return Err(contract_err(format!(
            "output {output_name:?} element type {}, expected float32",
            shape.element_type
        )));
    }
    let odims = &shape.dims;
    if odims.len() != 4 || (odims[0] > 0 && odims[0] != 1) {
        return Err(contract_err(format!(
            "output {output_name:?} has shape {odims:?}, expected [1, K, h, w] heatmaps"
        )));
    }
    let names_meta: Option<Vec<String>> = sidecar.keypoint_names.clone().or_else(|| {
        meta.get("keypoint_names")
            .map(|s| s.split(',').map(|n| n.trim().to_string()).collect())
    });
    let num_keypoints = resolve_dim(
        KEYPOINT_CONTRACT,
        "keypoint count K",
        odims[1],
        names_meta.as_ref().map(|n| n.len() as u32),
    )? as usize;
    if num_keypoints == 0 || num_keypoints > MAX_KEYPOINTS {
        return Err(contract_err(format!(
            "K = {num_keypoints} keypoints, expected 1..={MAX_KEYPOINTS}"
        )));
    }
    let heatmap_height = resolve_dim(
        KEYPOINT_CONTRACT,
        "heatmap height",
        odims[2],
        sidecar
            .heatmap_height
            .or_else(|| meta_u32("heatmap_height")),
    )?;
    let heatmap_width = resolve_dim(
        KEYPOINT_CONTRACT,
        "heatmap width",
        odims[3],
        sidecar.heatmap_width.or_else(|| meta_u32("heatmap_width")),
    )?;
    if heatmap_width > input_width || heatmap_height > input_height {
        return Err(contract_err(format!(
            "heatmaps {heatmap_width}x{heatmap_height} are larger than the input {input_width}x{input_height}"
        )));
    }

    let triple = |key: &str,
                  side: Option<[f32; 3]>,
                  default: [f32; 3]|
     -> Result<[f32; 3], DescriptionError> {
        if let Some(v) = side {
            return Ok(v);
        }
        match meta.get(key) {
            Some(s) => parse_triple(s)
                .ok_or_else(|| desc_err(format!("{key} = {s:?} is not three numbers"))),
            None => Ok(default),
        }
    };
    let mean = triple("input_mean", sidecar.input_mean, [0.0; 3])?;
    let std = triple("input_std", sidecar.input_std, [1.0; 3])?;
    if std.iter().any(|s| !s.is_finite() || s.abs() <= 1e-12) || mean.iter().any(|m| !m.is_finite())
    {
        return Err(desc_err(format!(
            "input_mean {mean:?} / input_std {std:?} are not usable"
        )));
    }
    let crop_margin = match sidecar.crop_margin {
        Some(m) => m,
        None => match meta.get("crop_margin") {
            Some(s) => s
                .trim()
                .parse::<f64>()
                .map_err(|_| desc_err(format!("crop_margin = {s:?} is not a number")))?,
            None => DEFAULT_CROP_MARGIN,
        },
    };
    if !(crop_margin > 0.0 && crop_margin.is_finite()) {
        return Err(desc_err(format!(
            "crop_margin {crop_margin} must be positive"
        )));
    }
    let names = names_meta.unwrap_or_else(|| {
        (0..num_keypoints)
            .map(|i| match CAR_KEYPOINT_NAMES.get(i) {
                Some(n) => n.to_string(),
                None => format!("kp{i}"),
            })
            .collect()
    });
    if names.len() != num_keypoints {
        return Err(desc_err(format!(
            "{} keypoint names for {num_keypoints} heatmaps",
            names.len()
        )));
    }
    check_car_names(&names)?;
    Ok((
        KeypointModelSpec {
            input_name: input.name.clone(),
            input_width,
            input_height,
            output_name,
            heatmap_width,
            heatmap_height,
            num_keypoints,
            mean,
            std,
            crop_margin,
            names,
        },
        output_index,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fuzz targets' input format (`fuzz/fuzz_targets/perception_description.rs`):
    /// sidecar JSON, `key=value` metadata lines, `in|out NAME TYPE dims` tensor lines,
    /// separated by `%%` lines.
    fn describe_text(text: &str) -> Result<(KeypointModelSpec, usize), DescriptionError> {
        let mut sections = text.split("\n%%\n");
        let sidecar = match sections.next().unwrap_or("").trim() {
            "" => Sidecar::default(),
            json => Sidecar::parse(json).unwrap(),
        };
        let meta: HashMap<String, String> = sections
            .next()
            .unwrap_or("")
            .lines()
            .filter_map(|l| l.split_once('='))
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        let (mut inputs, mut outputs) = (Vec::new(), Vec::new());
        for line in sections.next().unwrap_or("").lines() {
            let p: Vec<&str> = line.split_whitespace().collect();
            let t = DeclaredTensor {
                name: p[1].to_string(),
                shape: Some(TensorShape {
                    float32: p[2] == "f32",
                    element_type: p[2].to_string(),
                    dims: p[3].split(',').map(|d| d.parse().unwrap()).collect(),
                }),
            };
            if p[0] == "in" {
                inputs.push(t)
            } else {
                outputs.push(t)
            }
        }
        describe_keypoint_model(&sidecar, &meta, &inputs, &outputs)
    }

    /// Fuzzing regression (target `perception_description`, the input kept in
    /// `tests/fuzz_regressions/`): a dynamic-size model described as 2411111111 x 192 was
    /// accepted, and loading it would have allocated a 5.5 TB input buffer.
    #[test]
    fn an_input_too_large_to_allocate_is_refused() {
        let input = include_str!("../tests/fuzz_regressions/description-huge-input");
        let e = describe_text(input).unwrap_err();
        assert!(e.to_string().contains("larger than 4096x4096"), "{e}");
        // The largest accepted input, and one pixel more.
        let names = CAR_KEYPOINT_NAMES.join(",");
        let text = |w: u32| {
            format!(
                "\n%%\nkeypoint_names={names}\ninput_width={w}\ninput_height=4096\n\
                 heatmap_width=64\nheatmap_height=64\n%%\n\
                 in input f32 1,3,-1,-1\nout heatmaps f32 1,14,-1,-1\n"
            )
        };
        assert_eq!(
            describe_text(&text(MAX_INPUT_SIDE)).unwrap().0.input_width,
            4096
        );
        assert!(describe_text(&text(MAX_INPUT_SIDE + 1)).is_err());
    }

    #[test]
    fn detector_names_find_the_car_class() {
        assert_eq!(
            car_class_from_names("{0: 'person', 1: 'bicycle', 2: 'car'}"),
            Some(2)
        );
        assert_eq!(car_class_from_names("{0: 'car'}"), Some(0));
        assert_eq!(car_class_from_names("{0: 'person', 1: 'cart'}"), None);
    }
}
