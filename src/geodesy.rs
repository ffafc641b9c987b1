//! WGS-84 geodesy: geodetic (lat°, lon°, h m) ↔ ECEF ↔ local NED (conventions.md:
//! "convert to n exactly, not with a flat-earth shortcut"). Pure functions.

use nalgebra::{Matrix3, Vector3};

/// WGS-84 semi-major axis (m).
pub const A: f64 = 6_378_137.0;
/// WGS-84 flattening.
pub const F: f64 = 1.0 / 298.257_223_563;
/// First eccentricity squared.
pub const E2: f64 = F * (2.0 - F);

/// Geodetic → ECEF (m).
pub fn geodetic_to_ecef(lat_deg: f64, lon_deg: f64, h_m: f64) -> Vector3<f64> {
    let (sp, cp) = lat_deg.to_radians().sin_cos();
    let (sl, cl) = lon_deg.to_radians().sin_cos();
    let n = A / (1.0 - E2 * sp * sp).sqrt();
    Vector3::new(
        (n + h_m) * cp * cl,
        (n + h_m) * cp * sl,
        (n * (1.0 - E2) + h_m) * sp,
    )
}

/// ECEF → geodetic (lat°, lon°, h m), the exact inverse of [`geodetic_to_ecef`].
///
/// Fixed-point iteration on the latitude; started from the h = 0 solution it contracts by
/// about e²·h/N per step, so near the surface it converges in 2–3 steps. The height uses
/// the form p·cosφ + z·sinφ − a·√(1 − e² sin²φ), which stays accurate at the poles.
pub fn ecef_to_geodetic(x: &Vector3<f64>) -> (f64, f64, f64) {
    let p = x.x.hypot(x.y);
    let lon = x.y.atan2(x.x);
    let mut lat = x.z.atan2(p * (1.0 - E2));
    for _ in 0..50 {
        let (sp, cp) = lat.sin_cos();
        let w = (1.0 - E2 * sp * sp).sqrt();
        let n = A / w;
        let h = p * cp + x.z * sp - A * w;
        let next = x.z.atan2(p * (1.0 - E2 * n / (n + h)));
        let done = (next - lat).abs() < 1e-15;
        lat = next;
        if done {
            break;
        }
    }
    let (sp, cp) = lat.sin_cos();
    let h = p * cp + x.z * sp - A * (1.0 - E2 * sp * sp).sqrt();
    (lat.to_degrees(), lon.to_degrees(), h)
}

/// C_e^n: ECEF coordinates → NED coordinates of the local level frame at (lat, lon).
/// (The geodetic normal does not depend on the height.)
pub fn rot_ecef_to_ned(lat_deg: f64, lon_deg: f64) -> Matrix3<f64> {
    let (sp, cp) = lat_deg.to_radians().sin_cos();
    let (sl, cl) = lon_deg.to_radians().sin_cos();
    Matrix3::new(
        -sp * cl,
        -sp * sl,
        cp,
        -sl,
        cl,
        0.0,
        -cp * cl,
        -cp * sl,
        -sp,
    )
}

/// A local-level NED tangent frame: origin at geodetic (lat°, lon°, h m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tangent {
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
}

impl Tangent {
    pub fn origin_ecef(&self) -> Vector3<f64> {
        geodetic_to_ecef(self.lat, self.lon, self.h)
    }

    /// C_e^n of this tangent frame.
    pub fn rot_ecef_to_ned(&self) -> Matrix3<f64> {
        rot_ecef_to_ned(self.lat, self.lon)
    }

    pub fn ecef_to_ned(&self, x_e: &Vector3<f64>) -> Vector3<f64> {
        self.rot_ecef_to_ned() * (x_e - self.origin_ecef())
    }

    pub fn ned_to_ecef(&self, x_n: &Vector3<f64>) -> Vector3<f64> {
        self.origin_ecef() + self.rot_ecef_to_ned().transpose() * x_n
    }

    /// Geodetic position → NED coordinates in this frame (m).
    pub fn ned(&self, lat_deg: f64, lon_deg: f64, h_m: f64) -> Vector3<f64> {
        self.ecef_to_ned(&geodetic_to_ecef(lat_deg, lon_deg, h_m))
    }

    /// NED coordinates in this frame → geodetic (lat°, lon°, h m).
    pub fn geodetic(&self, x_n: &Vector3<f64>) -> (f64, f64, f64) {
        ecef_to_geodetic(&self.ned_to_ecef(x_n))
    }

    /// C_l^n: the local level (NED) frame l at geodetic (lat, lon) → this tangent frame.
    /// An INS reports C_b^l; C_b^n = C_l^n · C_b^l.
    pub fn rot_local_to_tangent(&self, lat_deg: f64, lon_deg: f64) -> Matrix3<f64> {
        self.rot_ecef_to_ned() * rot_ecef_to_ned(lat_deg, lon_deg).transpose()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PLACES: [(f64, f64, f64); 8] = [
        (0.0, 0.0, 0.0),
        (43.7735, -79.5019, 190.0),
        (-33.86, 151.21, 58.0),
        (69.65, 18.96, 10.0),
        (89.99, 45.0, 1000.0),
        (-89.9999, -120.0, 2500.0),
        (27.98, 86.92, 8848.0),
        (0.5, 179.99, -100.0),
    ];

    #[test]
    fn geodetic_ecef_round_trip() {
        for &(lat, lon, h) in &PLACES {
            let x = geodetic_to_ecef(lat, lon, h);
            let (la, lo, hh) = ecef_to_geodetic(&x);
            assert!((la - lat).to_radians().abs() < 1e-9, "{lat} {la}");
            assert!((lo - lon).to_radians().abs() < 1e-9, "{lon} {lo}");
            assert!((hh - h).abs() < 1e-6, "{h} {hh}");
            assert!((geodetic_to_ecef(la, lo, hh) - x).norm() < 1e-6);
        }
    }

    #[test]
    fn known_values() {
        assert!((geodetic_to_ecef(0.0, 0.0, 0.0) - Vector3::new(A, 0.0, 0.0)).norm() < 1e-9);
        assert!(
            (geodetic_to_ecef(0.0, 90.0, 10.0) - Vector3::new(0.0, A + 10.0, 0.0)).norm() < 1e-8
        );
        let b = A * (1.0 - F);
        assert!((geodetic_to_ecef(90.0, 0.0, 0.0) - Vector3::new(0.0, 0.0, b)).norm() < 1e-8);
        assert!((b - 6_356_752.314_245).abs() < 1e-5);
        let (lat, _, h) = ecef_to_geodetic(&Vector3::new(0.0, 0.0, -b - 5.0));
        assert!((lat + 90.0).abs() < 1e-12 && (h - 5.0).abs() < 1e-8);
        // At the equator / prime meridian: north = +z_e, east = +y_e, down = −x_e.
        let t = Tangent {
            lat: 0.0,
            lon: 0.0,
            h: 0.0,
        };
        let ned = t.ecef_to_ned(&Vector3::new(A - 3.0, 2.0, 1.0));
        assert!((ned - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-9);
    }

    #[test]
    fn ned_round_trip() {
        for &(lat, lon, h) in &PLACES {
            let t = Tangent { lat, lon, h };
            assert!(t.ned(lat, lon, h).norm() < 1e-6);
            for d in [
                Vector3::new(150.0, -80.0, 1.5),
                Vector3::new(-2000.0, 3000.0, -40.0),
            ] {
                let (la, lo, hh) = t.geodetic(&d);
                assert!((t.ned(la, lo, hh) - d).norm() < 1e-6);
                assert!(
                    (t.ned_to_ecef(&t.ecef_to_ned(&(t.origin_ecef() + d))) - t.origin_ecef() - d)
                        .norm()
                        < 1e-6
                );
            }
            let c = t.rot_ecef_to_ned();
            assert!(
                (c * c.transpose() - Matrix3::identity()).norm() < 1e-14
                    && (c.determinant() - 1.0).abs() < 1e-14
            );
        }
    }

    #[test]
    fn local_level_rotation() {
        let t = Tangent {
            lat: 43.7735,
            lon: -79.5019,
            h: 190.0,
        };
        assert!((t.rot_local_to_tangent(t.lat, t.lon) - Matrix3::identity()).norm() < 1e-15);
        // 0.01° further north: the local down tilts towards −north by exactly Δlat.
        let d = 0.01f64.to_radians();
        let down = t.rot_local_to_tangent(t.lat + 0.01, t.lon) * Vector3::z();
        assert!((down - Vector3::new(-d.sin(), 0.0, d.cos())).norm() < 1e-12);
        // 1 km east: the frames differ by about Δλ about the polar axis (≈ 2.2e-4 rad here,
        // the meridian convergence included), plus a tiny Δφ.
        let (la, lo, _) = t.geodetic(&Vector3::new(0.0, 1000.0, 0.0));
        let c = t.rot_local_to_tangent(la, lo);
        let angle = crate::so3::log(&c).norm();
        assert!(
            (angle - (lo - t.lon).to_radians().abs()).abs() < 1e-7,
            "{angle}"
        );
        assert!(
            (angle - 1000.0 / (6.389e6 * t.lat.to_radians().cos())).abs() < 1e-6,
            "{angle}"
        );
        // Local up at that point ∥ the ellipsoid normal from its ECEF position.
        let normal = t.rot_ecef_to_ned() * rot_ecef_to_ned(la, lo).transpose() * -Vector3::z();
        let (sp, cp) = la.to_radians().sin_cos();
        let (sl, cl) = lo.to_radians().sin_cos();
        let up_e = Vector3::new(cp * cl, cp * sl, sp);
        assert!((t.rot_ecef_to_ned() * up_e - normal).norm() < 1e-14);
    }
}
