//! Length units of the files and numbers clients send. Internally everything is metres; a
//! client's units are converted on the way in and back on the way out, so that a CAD file
//! exported in millimetres and a scanner that reports millimetres just work.

use std::fmt;
use std::str::FromStr;

use super::{PointCloud, Shape};

/// A unit of length a client may declare.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Units {
    #[default]
    M,
    Cm,
    Mm,
    In,
}

/// Why a units name was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown units {0:?}: use m, cm, mm or in")]
pub struct UnknownUnits(pub String);

impl Units {
    pub const ALL: [Units; 4] = [Units::M, Units::Cm, Units::Mm, Units::In];

    /// Metres in one of this unit.
    pub fn metres(self) -> f64 {
        match self {
            Units::M => 1.0,
            Units::Cm => 0.01,
            Units::Mm => 0.001,
            Units::In => 0.0254,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Units::M => "m",
            Units::Cm => "cm",
            Units::Mm => "mm",
            Units::In => "in",
        }
    }

    /// The unit that puts a part whose size reads `number` in the range bin-picked parts
    /// have (about 1 cm to 1 m), nearest to 10 cm on a log scale: the likely unit of a file
    /// whose declared one gives an implausible size.
    pub fn likely_for_part(number: f64) -> Units {
        let off = |u: Units| ((number * u.metres()).max(1e-300) / 0.1).ln().abs();
        Units::ALL.into_iter().min_by(|a, b| off(*a).total_cmp(&off(*b))).unwrap_or_default()
    }
}

impl fmt::Display for Units {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Units {
    type Err = UnknownUnits;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "" | "m" | "metre" | "meter" | "metres" | "meters" => Ok(Units::M),
            "cm" => Ok(Units::Cm),
            "mm" => Ok(Units::Mm),
            "in" | "inch" | "inches" => Ok(Units::In),
            _ => Err(UnknownUnits(s.to_string())),
        }
    }
}

/// Multiplies every coordinate by `factor` (normals keep their direction).
pub fn scale_cloud(cloud: &mut PointCloud, factor: f32) {
    for p in &mut cloud.points {
        p.coords *= factor;
    }
}

/// A shape read in `units`, in metres.
pub fn shape_to_metres(shape: Shape, units: Units) -> Shape {
    if units == Units::M {
        return shape;
    }
    let f = units.metres() as f32;
    match shape {
        Shape::Cloud(mut c) => {
            scale_cloud(&mut c, f);
            Shape::Cloud(c)
        }
        Shape::Mesh(mut m) => {
            for v in &mut m.vertices {
                v.coords *= f;
            }
            Shape::Mesh(m)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn names_round_trip_and_unknown_ones_are_refused() {
        for u in Units::ALL {
            assert_eq!(u.name().parse::<Units>().unwrap(), u);
        }
        assert_eq!("MM".parse::<Units>().unwrap(), Units::Mm);
        assert!("furlong".parse::<Units>().unwrap_err().to_string().contains("mm"));
    }

    #[test]
    fn the_likely_unit_puts_a_part_near_ten_centimetres() {
        assert_eq!(Units::likely_for_part(60.0), Units::Mm);
        assert_eq!(Units::likely_for_part(0.06), Units::M);
        assert_eq!(Units::likely_for_part(9.0), Units::Cm);
        assert_eq!(Units::likely_for_part(3.0), Units::In);
    }

    #[test]
    fn shapes_are_scaled_to_metres() {
        let c = PointCloud::new(vec![Point3::new(10.0f32, -20.0, 1000.0)]);
        let Shape::Cloud(m) = shape_to_metres(Shape::Cloud(c), Units::Mm) else { unreachable!() };
        assert!((m.points[0] - Point3::new(0.01, -0.02, 1.0)).norm() < 1e-7);
    }
}
