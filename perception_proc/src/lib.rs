//! The perception process: frame sources, keypoint and detector models, heatmap decoding, publishing.
