//! A keypoint model's description as `KeypointModel::load` reads it, without ONNX
//! Runtime: the sidecar JSON (`Sidecar::parse`), the `metadata_props` entries and the
//! declared tensors through `describe_keypoint_model`, and the detector's `names` entry
//! through `car_class_from_names`. A description that is accepted must be one the loader
//! can use: the car's keypoints, heatmaps no larger than the input, finite normalisation,
//! a usable crop, and an input buffer of bounded size (it is allocated at load).
//!
//! Input: three sections separated by a line `%%`: the sidecar JSON (blank: none),
//! metadata lines `key=value`, tensor lines `in|out NAME TYPE d0,d1,..` (TYPE `f32` is
//! float32, `-` not a tensor, anything else another element type).
#![no_main]

use std::collections::HashMap;

use firmware_core::category::CAR_KEYPOINT_NAMES;
use libfuzzer_sys::fuzz_target;
use perception_proc::description::{
    car_class_from_names, describe_keypoint_model, DeclaredTensor, Sidecar, TensorShape,
};
use perception_proc::{BoxPx, CropTransform};

/// Largest input buffer the loader may be asked to allocate, bytes.
const MAX_INPUT_BYTES: usize = 1 << 30;

fn tensor(line: &str) -> Option<(bool, DeclaredTensor)> {
    let mut parts = line.split_whitespace();
    let input = match parts.next()? {
        "in" => true,
        "out" => false,
        _ => return None,
    };
    let name = parts.next()?.to_string();
    let ty = parts.next()?;
    let dims: Vec<i64> = parts
        .next()
        .unwrap_or("")
        .split(',')
        .filter_map(|d| d.trim().parse().ok())
        .collect();
    let shape = (ty != "-").then(|| TensorShape {
        float32: ty == "f32",
        element_type: ty.to_string(),
        dims,
    });
    Some((input, DeclaredTensor { name, shape }))
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let mut sections = text.split("\n%%\n");
    let sidecar_text = sections.next().unwrap_or("");
    let meta_text = sections.next().unwrap_or("");
    let tensor_text = sections.next().unwrap_or("");
    let sidecar = if sidecar_text.trim().is_empty() {
        Sidecar::default()
    } else {
        match Sidecar::parse(sidecar_text) {
            Ok(s) => s,
            Err(_) => return,
        }
    };
    let meta: HashMap<String, String> = meta_text
        .lines()
        .filter_map(|l| l.split_once('='))
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    let (mut inputs, mut outputs) = (Vec::new(), Vec::new());
    for (is_input, t) in tensor_text.lines().filter_map(tensor) {
        if is_input {
            inputs.push(t);
        } else {
            outputs.push(t);
        }
    }
    if let Some(names) = meta.get("names") {
        let _ = car_class_from_names(names);
    }
    let Ok((spec, output_index)) = describe_keypoint_model(&sidecar, &meta, &inputs, &outputs)
    else {
        return;
    };
    assert!(output_index < outputs.len());
    assert_eq!(outputs[output_index].name, spec.output_name);
    assert_eq!(spec.num_keypoints, CAR_KEYPOINT_NAMES.len());
    assert!(spec
        .names
        .iter()
        .map(String::as_str)
        .eq(CAR_KEYPOINT_NAMES.iter().copied()));
    assert!(spec.heatmap_width >= 1 && spec.heatmap_width <= spec.input_width);
    assert!(spec.heatmap_height >= 1 && spec.heatmap_height <= spec.input_height);
    assert!(spec.mean.iter().chain(&spec.std).all(|v| v.is_finite()));
    assert!(spec.std.iter().all(|s| s.abs() > 1e-12));
    assert!(spec.crop_margin > 0.0 && spec.crop_margin.is_finite());
    // What the loader allocates for the input: 3 * W * H floats.
    let input_bytes = 3usize
        .saturating_mul(spec.input_width as usize)
        .saturating_mul(spec.input_height as usize)
        .saturating_mul(4);
    assert!(
        input_bytes <= MAX_INPUT_BYTES,
        "a description asks for a {input_bytes}-byte input buffer"
    );
    let car = BoxPx {
        x_min: 100.0,
        y_min: 80.0,
        x_max: 420.0,
        y_max: 300.0,
    };
    let crop = CropTransform::for_box(&car, spec.crop_margin, spec.input_width, spec.input_height);
    assert!(crop.is_some(), "an accepted spec must crop a valid box");
});
