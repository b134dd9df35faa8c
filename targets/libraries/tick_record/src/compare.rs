//! The core's outputs as a list of named fields, and the first field whose bits differ
//! between a logged and a replayed tick. Floats are compared by their bits: a replay is
//! exact or it is not.

use core::fmt;

use crate::outputs::CoreOutputs;

/// Number of fields [`CoreOutputs::fields`] lists (arrays count once per element).
pub const OUTPUT_FIELDS: usize = 44;

/// A field's name: the record's field and, for an array, the element.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FieldName {
    /// The field, e.g. `command.linear_m_s`.
    pub field: &'static str,
    /// The element of an array field.
    pub index: Option<u8>,
}

impl fmt::Display for FieldName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.index {
            Some(i) => write!(f, "{}[{}]", self.field, i),
            None => f.write_str(self.field),
        }
    }
}

/// A field's value, as bits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FieldBits {
    /// An integer field.
    Int(u64),
    /// A float field's IEEE-754 bits.
    Float(u64),
}

impl fmt::Display for FieldBits {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            FieldBits::Int(v) => write!(f, "{v}"),
            FieldBits::Float(b) => write!(f, "{:e} (bits {b:016x})", f64::from_bits(b)),
        }
    }
}

/// One output field.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Field {
    /// Its name.
    pub name: FieldName,
    /// Its value.
    pub bits: FieldBits,
}

/// The first field that differs between two ticks' outputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Difference {
    /// The field.
    pub name: FieldName,
    /// What the log holds.
    pub logged: FieldBits,
    /// What the replay gave.
    pub replayed: FieldBits,
}

struct FieldList {
    fields: [Field; OUTPUT_FIELDS],
    len: usize,
}

impl FieldList {
    fn push(&mut self, field: &'static str, index: Option<u8>, bits: FieldBits) {
        if let Some(slot) = self.fields.get_mut(self.len) {
            *slot = Field {
                name: FieldName { field, index },
                bits,
            };
        }
        self.len += 1;
    }
    fn int(&mut self, field: &'static str, v: u64) {
        self.push(field, None, FieldBits::Int(v));
    }
    fn float(&mut self, field: &'static str, v: f64) {
        self.push(field, None, FieldBits::Float(v.to_bits()));
    }
    fn floats(&mut self, field: &'static str, v: &[f64]) {
        for (i, x) in (0u8..).zip(v) {
            self.push(field, Some(i), FieldBits::Float(x.to_bits()));
        }
    }
}

impl CoreOutputs {
    /// Every field in the record's order (`TICK_LAYOUT`'s `out.*`), arrays element by
    /// element.
    pub fn fields(&self) -> [Field; OUTPUT_FIELDS] {
        let blank = Field {
            name: FieldName {
                field: "",
                index: None,
            },
            bits: FieldBits::Int(0),
        };
        let mut l = FieldList {
            fields: [blank; OUTPUT_FIELDS],
            len: 0,
        };
        let c = &self.command;
        l.int("command.time_ns", c.time_ns);
        l.int("command.frame", u64::from(c.frame));
        l.int("command.hold", u64::from(c.hold));
        l.floats("command.linear_m_s", &c.linear_m_s);
        l.floats("command.angular_rad_s", &c.angular_rad_s);
        l.int("state", u64::from(self.state));
        l.int("hold_reason", u64::from(self.hold_reason));
        l.int("processed_frame", self.processed_frame);
        l.int("keypoints_used", u64::from(self.keypoints_used));
        l.int("map_points", u64::from(self.map_points));
        l.int("alignment", u64::from(self.alignment));
        l.int("pose_flags", u64::from(self.pose_flags));
        l.floats("world_from_camera", &self.world_from_camera);
        l.floats("world_from_desired", &self.world_from_desired);
        l.float("position_error_m", self.position_error_m);
        l.float("rotation_error_rad", self.rotation_error_rad);
        l.float("yaw_error_rad", self.yaw_error_rad);
        l.float("reprojection_rms_px", self.reprojection_rms_px);
        l.int("frames_rejected", self.frames_rejected);
        l.int("stale_ticks", self.stale_ticks);
        l.int("tracking_failures", self.tracking_failures);
        l.int("guidance", u64::from(self.guidance));
        l.float("alignment_uncertainty", self.alignment_uncertainty);
        l.float("filtered_position_error_m", self.filtered_position_error_m);
        l.float("position_error_spread_m", self.position_error_spread_m);
        l.float("converged_threshold_m", self.converged_threshold_m);
        l.float("standoff_distance_m", self.standoff_distance_m);
        l.float("standoff_radius_m", self.standoff_radius_m);
        debug_assert_eq!(l.len, OUTPUT_FIELDS);
        l.fields
    }
}

/// The first field, in the record's order, whose bits differ.
pub fn first_difference(logged: &CoreOutputs, replayed: &CoreOutputs) -> Option<Difference> {
    logged
        .fields()
        .iter()
        .zip(replayed.fields().iter())
        .find(|(a, b)| a.bits != b.bits)
        .map(|(a, b)| Difference {
            name: a.name,
            logged: a.bits,
            replayed: b.bits,
        })
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::string::ToString;

    use super::*;
    use crate::codec::TICK_LAYOUT;

    #[test]
    fn the_fields_are_the_layouts_outputs_in_order() {
        // Each `out.` entry of the layout, arrays expanded, names the same field.
        let mut expected = std::vec::Vec::new();
        for (name, ty) in TICK_LAYOUT {
            let Some(field) = name.strip_prefix("out.") else {
                continue;
            };
            let n = ty
                .strip_prefix("[f64; ")
                .and_then(|r| r.strip_suffix(']'))
                .map(|n| n.parse::<usize>().unwrap());
            match n {
                Some(n) => expected.extend((0..n).map(|i| std::format!("{field}[{i}]"))),
                None => expected.push(field.to_string()),
            }
        }
        let got: std::vec::Vec<_> = CoreOutputs::default()
            .fields()
            .iter()
            .map(|f| f.name.to_string())
            .collect();
        assert_eq!(got, expected);
    }

    #[test]
    fn equal_outputs_have_no_difference_even_with_nan() {
        let a = CoreOutputs::default();
        assert!(a.position_error_m.is_nan());
        assert_eq!(first_difference(&a, &a), None);
    }

    #[test]
    fn one_flipped_bit_is_found_and_named() {
        let a = CoreOutputs::default();
        for i in 0..OUTPUT_FIELDS {
            let mut b = a;
            flip_field(&mut b, i);
            let d = first_difference(&a, &b).expect("the flipped field");
            assert_eq!(d.name, a.fields()[i].name, "field {i}");
            assert_ne!(d.logged, d.replayed);
        }
        let mut b = a;
        b.command.linear_m_s[0] = f64::from_bits(b.command.linear_m_s[0].to_bits() ^ 1);
        let d = first_difference(&a, &b).unwrap();
        assert_eq!(d.name.to_string(), "command.linear_m_s[0]");
        assert_eq!(d.logged.to_string(), "0e0 (bits 0000000000000000)");
        assert_eq!(d.replayed, FieldBits::Float(1));
        // Negative zero is another value.
        let mut c = a;
        c.world_from_camera[3] = -0.0;
        assert_eq!(
            first_difference(&a, &c).unwrap().name.to_string(),
            "world_from_camera[3]"
        );
    }

    /// Flips the lowest bit of the `i`th field of [`CoreOutputs::fields`].
    fn flip_field(o: &mut CoreOutputs, i: usize) {
        fn f(x: &mut f64) {
            *x = f64::from_bits(x.to_bits() ^ 1);
        }
        match i {
            0 => o.command.time_ns ^= 1,
            1 => o.command.frame ^= 1,
            2 => o.command.hold ^= 1,
            3..=5 => f(&mut o.command.linear_m_s[i - 3]),
            6..=8 => f(&mut o.command.angular_rad_s[i - 6]),
            9 => o.state ^= 1,
            10 => o.hold_reason ^= 1,
            11 => o.processed_frame ^= 1,
            12 => o.keypoints_used ^= 1,
            13 => o.map_points ^= 1,
            14 => o.alignment ^= 1,
            15 => o.pose_flags ^= 1,
            16..=22 => f(&mut o.world_from_camera[i - 16]),
            23..=29 => f(&mut o.world_from_desired[i - 23]),
            30 => f(&mut o.position_error_m),
            31 => f(&mut o.rotation_error_rad),
            32 => f(&mut o.yaw_error_rad),
            33 => f(&mut o.reprojection_rms_px),
            34 => o.frames_rejected ^= 1,
            35 => o.stale_ticks ^= 1,
            36 => o.tracking_failures ^= 1,
            37 => o.guidance ^= 1,
            38 => f(&mut o.alignment_uncertainty),
            39 => f(&mut o.filtered_position_error_m),
            40 => f(&mut o.position_error_spread_m),
            41 => f(&mut o.converged_threshold_m),
            42 => f(&mut o.standoff_distance_m),
            43 => f(&mut o.standoff_radius_m),
            _ => unreachable!(),
        }
    }
}
