//! The JSON Schemas of the Foxglove types crossvs writes, from the fields Foxglove
//! documents (docs.foxglove.dev, "Message schemas"): every field crossvs writes is
//! required and no other is allowed, so a message that would not display is refused by
//! any JSON Schema validator. Shared types are `$defs`, referenced with `$ref` (Foxglove
//! resolves internal references).

/// A Foxglove schema: its well-known name (what Foxglove recognises) and its JSON Schema.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Schema {
    /// Schema name, e.g. `foxglove.CompressedImage`.
    pub name: &'static str,
    /// JSON Schema (draft 2020-12), the MCAP schema record's data.
    pub json: &'static str,
}

/// `foxglove.CompressedImage`: a JPEG or PNG frame.
pub const COMPRESSED_IMAGE: Schema = Schema {
    name: "foxglove.CompressedImage",
    json: r##"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "foxglove.CompressedImage",
  "type": "object",
  "properties": {
    "timestamp": {"$ref": "#/$defs/Timestamp"},
    "frame_id": {"type": "string"},
    "data": {"type": "string", "contentEncoding": "base64"},
    "format": {"enum": ["jpeg", "png", "webp", "avif"]}
  },
  "required": ["timestamp", "frame_id", "data", "format"],
  "additionalProperties": false,
  "$defs": {
    "Timestamp": {"type": "object", "properties": {
      "sec": {"type": "integer", "minimum": 0, "maximum": 4294967295},
      "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
      "required": ["sec", "nsec"], "additionalProperties": false}
  }
}"##,
};

/// `foxglove.ImageAnnotations` with points annotations (the keypoints, the box).
pub const IMAGE_ANNOTATIONS: Schema = Schema {
    name: "foxglove.ImageAnnotations",
    json: r##"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "foxglove.ImageAnnotations",
  "type": "object",
  "properties": {
    "circles": {"type": "array", "maxItems": 0},
    "points": {"type": "array", "items": {"$ref": "#/$defs/PointsAnnotation"}},
    "texts": {"type": "array", "maxItems": 0}
  },
  "required": ["circles", "points", "texts"],
  "additionalProperties": false,
  "$defs": {
    "Timestamp": {"type": "object", "properties": {
      "sec": {"type": "integer", "minimum": 0, "maximum": 4294967295},
      "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
      "required": ["sec", "nsec"], "additionalProperties": false},
    "Color": {"type": "object", "properties": {
      "r": {"type": "number", "minimum": 0, "maximum": 1},
      "g": {"type": "number", "minimum": 0, "maximum": 1},
      "b": {"type": "number", "minimum": 0, "maximum": 1},
      "a": {"type": "number", "minimum": 0, "maximum": 1}},
      "required": ["r", "g", "b", "a"], "additionalProperties": false},
    "Point2": {"type": "object", "properties": {
      "x": {"type": "number"}, "y": {"type": "number"}},
      "required": ["x", "y"], "additionalProperties": false},
    "PointsAnnotation": {"type": "object", "properties": {
      "timestamp": {"$ref": "#/$defs/Timestamp"},
      "type": {"description": "0 UNKNOWN, 1 POINTS, 2 LINE_LOOP, 3 LINE_STRIP, 4 LINE_LIST",
               "type": "integer", "enum": [0, 1, 2, 3, 4]},
      "points": {"type": "array", "items": {"$ref": "#/$defs/Point2"}},
      "outline_color": {"$ref": "#/$defs/Color"},
      "outline_colors": {"type": "array", "items": {"$ref": "#/$defs/Color"}},
      "fill_color": {"$ref": "#/$defs/Color"},
      "thickness": {"type": "number", "minimum": 0}},
      "required": ["timestamp", "type", "points", "outline_color", "outline_colors",
                   "fill_color", "thickness"],
      "additionalProperties": false}
  }
}"##,
};

/// `foxglove.FrameTransforms`: poses as transforms between named frames.
pub const FRAME_TRANSFORMS: Schema = Schema {
    name: "foxglove.FrameTransforms",
    json: r##"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "foxglove.FrameTransforms",
  "type": "object",
  "properties": {
    "transforms": {"type": "array", "items": {"$ref": "#/$defs/FrameTransform"}}
  },
  "required": ["transforms"],
  "additionalProperties": false,
  "$defs": {
    "Timestamp": {"type": "object", "properties": {
      "sec": {"type": "integer", "minimum": 0, "maximum": 4294967295},
      "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
      "required": ["sec", "nsec"], "additionalProperties": false},
    "Vector3": {"type": "object", "properties": {
      "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}},
      "required": ["x", "y", "z"], "additionalProperties": false},
    "Quaternion": {"type": "object", "properties": {
      "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"},
      "w": {"type": "number"}},
      "required": ["x", "y", "z", "w"], "additionalProperties": false},
    "FrameTransform": {"type": "object", "properties": {
      "timestamp": {"$ref": "#/$defs/Timestamp"},
      "parent_frame_id": {"type": "string", "minLength": 1},
      "child_frame_id": {"type": "string", "minLength": 1},
      "translation": {"$ref": "#/$defs/Vector3"},
      "rotation": {"$ref": "#/$defs/Quaternion"}},
      "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation",
                   "rotation"],
      "additionalProperties": false}
  }
}"##,
};

/// `foxglove.SceneUpdate` with sphere and line primitives (map points, paths).
pub const SCENE_UPDATE: Schema = Schema {
    name: "foxglove.SceneUpdate",
    json: r##"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "foxglove.SceneUpdate",
  "type": "object",
  "properties": {
    "deletions": {"type": "array", "maxItems": 0},
    "entities": {"type": "array", "items": {"$ref": "#/$defs/SceneEntity"}}
  },
  "required": ["deletions", "entities"],
  "additionalProperties": false,
  "$defs": {
    "Timestamp": {"type": "object", "properties": {
      "sec": {"type": "integer", "minimum": 0, "maximum": 4294967295},
      "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
      "required": ["sec", "nsec"], "additionalProperties": false},
    "Duration": {"type": "object", "properties": {
      "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0,
      "maximum": 999999999}},
      "required": ["sec", "nsec"], "additionalProperties": false},
    "Vector3": {"type": "object", "properties": {
      "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}},
      "required": ["x", "y", "z"], "additionalProperties": false},
    "Quaternion": {"type": "object", "properties": {
      "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"},
      "w": {"type": "number"}},
      "required": ["x", "y", "z", "w"], "additionalProperties": false},
    "Pose": {"type": "object", "properties": {
      "position": {"$ref": "#/$defs/Vector3"},
      "orientation": {"$ref": "#/$defs/Quaternion"}},
      "required": ["position", "orientation"], "additionalProperties": false},
    "Color": {"type": "object", "properties": {
      "r": {"type": "number", "minimum": 0, "maximum": 1},
      "g": {"type": "number", "minimum": 0, "maximum": 1},
      "b": {"type": "number", "minimum": 0, "maximum": 1},
      "a": {"type": "number", "minimum": 0, "maximum": 1}},
      "required": ["r", "g", "b", "a"], "additionalProperties": false},
    "SpherePrimitive": {"type": "object", "properties": {
      "pose": {"$ref": "#/$defs/Pose"},
      "size": {"$ref": "#/$defs/Vector3"},
      "color": {"$ref": "#/$defs/Color"}},
      "required": ["pose", "size", "color"], "additionalProperties": false},
    "LinePrimitive": {"type": "object", "properties": {
      "type": {"description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST",
               "type": "integer", "enum": [0, 1, 2]},
      "pose": {"$ref": "#/$defs/Pose"},
      "thickness": {"type": "number", "minimum": 0},
      "scale_invariant": {"type": "boolean"},
      "points": {"type": "array", "items": {"$ref": "#/$defs/Vector3"}},
      "color": {"$ref": "#/$defs/Color"},
      "colors": {"type": "array", "items": {"$ref": "#/$defs/Color"}},
      "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}}},
      "required": ["type", "pose", "thickness", "scale_invariant", "points", "color",
                   "colors", "indices"],
      "additionalProperties": false},
    "SceneEntity": {"type": "object", "properties": {
      "timestamp": {"$ref": "#/$defs/Timestamp"},
      "frame_id": {"type": "string", "minLength": 1},
      "id": {"type": "string"},
      "lifetime": {"$ref": "#/$defs/Duration"},
      "frame_locked": {"type": "boolean"},
      "metadata": {"type": "array", "maxItems": 0},
      "arrows": {"type": "array", "maxItems": 0},
      "cubes": {"type": "array", "maxItems": 0},
      "spheres": {"type": "array", "items": {"$ref": "#/$defs/SpherePrimitive"}},
      "cylinders": {"type": "array", "maxItems": 0},
      "lines": {"type": "array", "items": {"$ref": "#/$defs/LinePrimitive"}},
      "triangles": {"type": "array", "maxItems": 0},
      "texts": {"type": "array", "maxItems": 0},
      "models": {"type": "array", "maxItems": 0}},
      "required": ["timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata",
                   "arrows", "cubes", "spheres", "cylinders", "lines", "triangles",
                   "texts", "models"],
      "additionalProperties": false}
  }
}"##,
};

/// Every schema of this crate.
pub const ALL: [Schema; 4] = [
    COMPRESSED_IMAGE,
    IMAGE_ANNOTATIONS,
    FRAME_TRANSFORMS,
    SCENE_UPDATE,
];
