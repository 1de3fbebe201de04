//! WGS-84 geodetic coordinates to the site's local east-north-up frame and back, through the
//! `map_3d` crate (ECEF on the WGS-84 ellipsoid, then rotation into the tangent plane at the
//! site origin): exact to floating point, no flat-earth approximation, at any distance.

use serde::{Deserialize, Serialize};

use crate::core::msg::Point;

/// The site frame's origin (the pad): latitude and longitude in degrees, altitude in metres
/// above the WGS-84 ellipsoid (MAVLink's `alt` is above mean sea level: give the origin's
/// altitude in the same reference the vehicles report).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Origin {
    pub lat: f64,
    pub lon: f64,
    pub alt: f64,
}

impl Origin {
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        if self.lat.is_nan() || self.lat.abs() > 90.0 {
            out.push(format!("origin.lat = {} must be in [-90, 90]", self.lat));
        }
        if self.lon.is_nan() || self.lon.abs() > 180.0 {
            out.push(format!("origin.lon = {} must be in [-180, 180]", self.lon));
        }
        if !self.alt.is_finite() {
            out.push(format!("origin.alt = {} must be finite", self.alt));
        }
        out
    }

    /// East, north, up of a geodetic point (degrees, degrees, metres), metres from the origin.
    pub fn enu(&self, lat: f64, lon: f64, alt: f64) -> Point {
        let (e, n, u) = map_3d::geodetic2enu(
            lat.to_radians(),
            lon.to_radians(),
            alt,
            self.lat.to_radians(),
            self.lon.to_radians(),
            self.alt,
            map_3d::Ellipsoid::WGS84,
        );
        [e, n, u]
    }

    /// The geodetic point (degrees, degrees, metres) at east, north, up from the origin.
    pub fn geodetic(&self, p: Point) -> (f64, f64, f64) {
        let (lat, lon, alt) = map_3d::enu2geodetic(
            p[0],
            p[1],
            p[2],
            self.lat.to_radians(),
            self.lon.to_radians(),
            self.alt,
            map_3d::Ellipsoid::WGS84,
        );
        (lat.to_degrees(), lon.to_degrees(), alt)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAD: Origin = Origin {
        lat: 47.397742,
        lon: 8.545594,
        alt: 488.0,
    };

    #[test]
    fn the_origin_is_zero_and_points_round_trip() {
        let o = PAD.enu(PAD.lat, PAD.lon, PAD.alt);
        assert!(o.iter().all(|v| v.abs() < 1e-6), "{o:?}");
        for p in [[120.0, -40.0, 30.0], [-9_000.0, 7_000.0, 500.0]] {
            let (lat, lon, alt) = PAD.geodetic(p);
            let back = PAD.enu(lat, lon, alt);
            for k in 0..3 {
                assert!((back[k] - p[k]).abs() < 1e-6, "{p:?} -> {back:?}");
            }
        }
    }

    /// One degree of latitude is ~111.2 km north here, and at 10 km the earth's curvature
    /// lowers the tangent plane by ~7.8 m: a flat-earth shortcut would get both wrong.
    #[test]
    fn north_and_curvature_are_those_of_the_ellipsoid() {
        let p = PAD.enu(PAD.lat + 1.0, PAD.lon, PAD.alt);
        assert!(
            p[0].abs() < 1.0 && (p[1] - 111_200.0).abs() < 300.0,
            "{p:?}"
        );
        let (lat, lon, _) = PAD.geodetic([10_000.0, 0.0, 0.0]);
        let on_ground = PAD.enu(lat, lon, PAD.alt);
        assert!((on_ground[2] + 7.85).abs() < 0.1, "{on_ground:?}");
    }
}
