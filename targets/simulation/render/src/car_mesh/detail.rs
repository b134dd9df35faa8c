//! The detail coordinates of a car's triangles: which procedural detail each one carries
//! (door seams and handles, tread, rims, lamps, plates, grille, windows) and where on it.

use super::*;

/// What the detail coordinates of a car's triangles are measured from.
pub(super) struct DetailLayout {
    pub(super) sides: [Side; 2],
    pub(super) hw: f64,
    pub(super) z0: f64,
    pub(super) z_belt: f64,
    pub(super) roof_z: f64,
    pub(super) x_ws: f64,
    pub(super) x_rw: f64,
    pub(super) doors: f32,
}

impl DetailLayout {
    /// The detail painted on triangle `t` (corners `p`, unit face normal `n`) and its
    /// corner coordinates (see [`Detail`]).
    pub(super) fn detail(
        &self,
        t: &Triangle,
        p: &[Point3<f64>; 3],
        n: &Vector3<f64>,
    ) -> (Detail, [[f32; 2]; 3]) {
        let none = (Detail::None, [[0.0; 2]; 3]);
        let c = Point3::from((p[0].coords + p[1].coords + p[2].coords) / 3.0);
        let side = &self.sides[usize::from(c.y < 0.0)];
        let uv = |f: &dyn Fn(&Point3<f64>) -> [f64; 2]| p.map(|q| f(&q).map(|v| v as f32));
        match t.material {
            Material::Paint => {
                let front = &side.front;
                let rear = &side.rear;
                if n.y.abs() > 0.7
                    && c.y.abs() > self.hw - 0.12
                    && c.z < self.z_belt - 0.02
                    && c.x < self.x_ws + 0.3
                    && c.x > self.x_rw - 0.3
                {
                    let (len, doors) = (self.x_ws - self.x_rw, f64::from(self.doors));
                    let (z0, zb) = (self.z0, self.z_belt);
                    (
                        Detail::DoorPanel,
                        uv(&|q| [(self.x_ws - q.x) / len * doors, (q.z - z0) / (zb - z0)]),
                    )
                } else if n.x > 0.5 && c.y.abs() < front.light[1] - front.lw {
                    // the front plate sits in the centre cell under the grille
                    let zc = 0.5 * (front.z_bumper + front.light[2] - front.lh);
                    (Detail::Plate, uv(&|q| [q.y, q.z - zc]))
                } else if n.x < -0.5
                    && c.y.abs() < rear.light[1] - rear.lw
                    && c.z > rear.light[2] - rear.lh - 0.01
                    && c.z < rear.light[2] + rear.lh + 0.01
                {
                    let zc = rear.light[2];
                    (Detail::Plate, uv(&|q| [q.y, q.z - zc]))
                } else {
                    none
                }
            }
            Material::Trim if n.x > 0.5 && c.x > side.front.light[0] - 0.3 => {
                (Detail::Grille, uv(&|q| [q.y, q.z]))
            }
            Material::HeadLight | Material::TailLight => {
                let f = if t.material == Material::HeadLight {
                    &side.front
                } else {
                    &side.rear
                };
                let detail = if t.material == Material::HeadLight {
                    Detail::HeadLens
                } else {
                    Detail::TailLens
                };
                let [_, ly, lz] = f.light;
                (
                    detail,
                    uv(&|q| [(q.y.abs() - ly) / f.lw, (q.z - lz) / f.lh]),
                )
            }
            Material::Glass if n.y.abs() > 0.5 && c.z > self.z_belt => {
                let (zb, zr) = (self.z_belt, self.roof_z);
                let (xr, len) = (self.x_rw, self.x_ws - self.x_rw);
                (
                    Detail::SideWindow,
                    uv(&|q| [(q.x - xr) / len, (q.z - zb) / (zr - zb)]),
                )
            }
            Material::Glass if n.x > 0.3 && c.z > self.z_belt => {
                let (zb, zr, hw) = (self.z_belt, self.roof_z, self.hw - 0.07);
                (
                    Detail::Windscreen,
                    uv(&|q| [q.y / hw, (q.z - zb) / (zr - zb)]),
                )
            }
            Material::Tyre | Material::Rim | Material::RimDark => {
                let w = side
                    .wheels
                    .iter()
                    .min_by(|a, b| {
                        let d = |w: &Wheel| (c.x - w.centre[0]).abs();
                        d(a).total_cmp(&d(b))
                    })
                    .copied()
                    .unwrap_or(side.wheels[0]);
                let [cx, _, cz] = w.centre;
                // angles unwrapped around the first corner off the axle, so a triangle
                // across the branch cut interpolates its angle continuously; a corner on
                // the axle (the hub) takes the mean of the others
                let raw = p.map(|q| (q.z - cz).atan2(q.x - cx));
                let off_axis = p.map(|q| (q.x - cx).hypot(q.z - cz) > 1e-6);
                let a0 = (0..3).find(|&k| off_axis[k]).map_or(0.0, |k| raw[k]);
                let unwrapped = raw.map(|a| {
                    a0 + (a - a0 + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                        - std::f64::consts::PI
                });
                let (sum, count) = (0..3)
                    .filter(|&k| off_axis[k])
                    .fold((0.0, 0.0), |(s, n), k| (s + unwrapped[k], n + 1.0));
                let centre_angle = if count > 0.0 { sum / count } else { 0.0 };
                let angles: [f64; 3] = core::array::from_fn(|k| {
                    if off_axis[k] {
                        unwrapped[k]
                    } else {
                        centre_angle
                    }
                });
                let angle = |q: &Point3<f64>| {
                    let k = p.iter().position(|v| v == q).unwrap_or(0);
                    angles[k]
                };
                let radius = |q: &Point3<f64>| (q.x - cx).hypot(q.z - cz);
                if t.material == Material::Tyre {
                    if n.y.abs() < 0.5 {
                        (Detail::Tread, uv(&|q| [angle(q) * w.radius, q.y.abs()]))
                    } else {
                        (Detail::Sidewall, uv(&|q| [angle(q), radius(q) / w.radius]))
                    }
                } else if n.y.abs() > 0.7 {
                    let r_rim = RIM_FRACTION * w.radius;
                    (
                        Detail::RimFace,
                        uv(&|q| [angle(q) / std::f64::consts::TAU, radius(q) / r_rim]),
                    )
                } else {
                    none
                }
            }
            _ => none,
        }
    }
}
