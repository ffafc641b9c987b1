//! GPS/INS handling for step 2: every record converted to n (the NED tangent frame at the
//! FIRST record, exact geodesy), attitude C_b^n = C_l^n · C_b^l (conventions "Attitude
//! from a GPS/INS"), then interpolated to the camera epochs: positions by a cubic
//! Hermite interpolant with finite-difference (Catmull–Rom) tangents, attitude by
//! quaternion slerp. The interpolated solution carries the 1σ of its errors, propagated
//! from the records' sigmas through the interpolation weights under the configured
//! error model (white: Σ w², Gauss–Markov: Σ w_a w_b ρ_ab).

use crate::dataset::GpsIns;
use crate::geodesy::Tangent;
use crate::so3;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// How the GPS/INS errors of one channel correlate in time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ErrorModel {
    /// Independent from sample to sample.
    White,
    /// First-order Gauss–Markov with correlation time `tau_s` (stationary sigma = the
    /// records' sd).
    GaussMarkov { tau_s: f64 },
}

impl ErrorModel {
    /// What step 2 assumes unless configured otherwise. A blended GPS/INS solution's
    /// errors are not white: its attitude and position wander over tens of seconds. A
    /// white model takes that wander for noise that averages out over the epochs and is
    /// several times over-confident about the bore-sight (tests/system.rs,
    /// `gauss_markov_errors_report`), silently. The opposite mismatch (this model, white
    /// errors) expects the increments to be far quieter than they are: step 2's gate
    /// then refuses most pairs, which the calibrator flags as `OUTLIERS_HIGH`
    /// (tests/calibrator.rs). Set `[gnss] error_correlation_s` to the receiver's.
    pub const DEFAULT: ErrorModel = ErrorModel::GaussMarkov { tau_s: 20.0 };

    /// Correlation of one channel's error between two instants `dt` apart.
    pub fn correlation(&self, dt: f64) -> f64 {
        match *self {
            ErrorModel::White => {
                if dt.abs() < 1e-9 {
                    1.0
                } else {
                    0.0
                }
            }
            ErrorModel::GaussMarkov { tau_s } => (-dt.abs() / tau_s).exp(),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackConfig {
    /// `at` returns None inside an interval between records longer than this (s).
    pub max_gap_s: f64,
    /// 1σ used for records without sd columns: N, E, D (m), roll, pitch, heading (deg).
    pub default_sd: [f64; 6],
    /// Time correlation of the record errors, for the interpolated sigmas.
    pub error_model: ErrorModel,
}

impl Default for TrackConfig {
    fn default() -> Self {
        TrackConfig {
            max_gap_s: TrackConfig::MAX_GAP_S,
            default_sd: [0.05, 0.05, 0.10, 0.05, 0.05, 0.20],
            error_model: ErrorModel::DEFAULT,
        }
    }
}

impl TrackConfig {
    /// The default `max_gap_s`: a few records of a 10–100 Hz solution; a slower logger
    /// needs more (`[gnss] max_gap_s`), with the interpolation error that comes with it.
    pub const MAX_GAP_S: f64 = 0.25;
}

impl From<ErrorModel> for TrackConfig {
    fn from(error_model: ErrorModel) -> Self {
        TrackConfig {
            error_model,
            ..TrackConfig::default()
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub enum TrackError {
    /// No usable record (none given, or every one dropped).
    Empty,
}

impl std::fmt::Display for TrackError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TrackError::Empty => write!(f, "no usable GPS/INS records"),
        }
    }
}

impl std::error::Error for TrackError {}

#[derive(Clone, Copy, Debug)]
struct Node {
    t: f64,
    lat: f64,
    lon: f64,
    pos: Vector3<f64>,
    q: UnitQuaternion<f64>,
    roll: f64,
    pitch: f64,
    heading: f64,
    /// N, E, D (m), roll, pitch, heading (rad).
    sd: [f64; 6],
}

/// The GPS/INS solution at one instant, in n.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NavSample {
    pub t: f64,
    /// C_b^n.
    pub rot_bn: Matrix3<f64>,
    /// X_b^n (m).
    pub pos: Vector3<f64>,
    /// C_l^n: the local level frame at this position → n (the position errors are NED
    /// in l).
    pub rot_ln: Matrix3<f64>,
    /// Roll and pitch of C_b^l (rad), for the Euler-error Jacobian.
    pub roll: f64,
    pub pitch: f64,
    /// 1σ of this (interpolated) solution's errors: N, E, D (m), roll, pitch, heading
    /// (rad), including `sigma_interp`.
    pub sigma: [f64; 6],
    /// The part of `sigma` that is an allowance for the interpolation error itself
    /// (independent of the records' errors): u(1−u)·|Δ²|, the largest slerp error for a
    /// kink of the angular rate inside the interval, for the attitude channels whose
    /// second difference Δ² around the interval exceeds 3× its noise (a rate kink
    /// between the samples, which slerp cannot follow; 0 elsewhere).
    pub sigma_interp: [f64; 6],
}

impl NavSample {
    /// E with ε = E·(δroll, δpitch, δheading): small Euler-angle errors as the body-frame
    /// rotation error of C_b = Ĉ_b·Exp(ε) (the ZYX body-rate matrix).
    pub fn euler_error_jacobian(&self) -> Matrix3<f64> {
        euler_rate_matrix(self.roll, self.pitch)
    }
}

pub fn euler_rate_matrix(roll: f64, pitch: f64) -> Matrix3<f64> {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    Matrix3::new(1.0, 0.0, -sp, 0.0, cr, sr * cp, 0.0, -sr, cr * cp)
}

/// C_b^l = Rz(heading) · Ry(pitch) · Rx(roll), radians.
pub fn euler_to_dcm(roll: f64, pitch: f64, heading: f64) -> Matrix3<f64> {
    so3::exp(&(Vector3::z() * heading))
        * so3::exp(&(Vector3::y() * pitch))
        * so3::exp(&(Vector3::x() * roll))
}

/// A record's body attitude C_b^n and position X_b^n in the tangent frame n.
pub fn body_in(tangent: &Tangent, r: &GpsIns) -> (Matrix3<f64>, Vector3<f64>) {
    let c_ln = tangent.rot_local_to_tangent(r.lat_deg, r.lon_deg);
    let (roll, pitch, heading) = (
        r.roll_deg.to_radians(),
        r.pitch_deg.to_radians(),
        r.heading_deg.to_radians(),
    );
    (
        c_ln * euler_to_dcm(roll, pitch, heading),
        tangent.ned(r.lat_deg, r.lon_deg, r.h_m),
    )
}

/// The GPS/INS records of a run, converted to n and ready for interpolation.
#[derive(Clone, Debug)]
pub struct GpsInsTrack {
    tangent: Tangent,
    nodes: Vec<Node>,
    cfg: TrackConfig,
    /// Records left out: a non-finite value or sd, or a time not after the last kept.
    dropped: usize,
}

impl GpsInsTrack {
    pub fn new(records: &[GpsIns]) -> Result<Self, TrackError> {
        Self::with_config(records, TrackConfig::default())
    }

    pub fn with_config(records: &[GpsIns], cfg: TrackConfig) -> Result<Self, TrackError> {
        let first = records.first().ok_or(TrackError::Empty)?;
        let tangent = Tangent {
            lat: first.lat_deg,
            lon: first.lon_deg,
            h: first.h_m,
        };
        Self::in_frame(records, cfg, tangent)
    }

    /// A track in a given n (a live run builds short tracks as records arrive, all in the
    /// frame of its first one). A record with a non-finite value or sd, or whose time is
    /// not after the last kept one's (a duplicate, a clock stepped back), is left out and
    /// counted ([`dropped`](Self::dropped)), as the live window does: one bad line must
    /// not cost the whole run its step 2.
    pub fn in_frame(
        records: &[GpsIns],
        cfg: TrackConfig,
        tangent: Tangent,
    ) -> Result<Self, TrackError> {
        let mut nodes = Vec::with_capacity(records.len());
        for r in records {
            let vals = [
                r.t,
                r.lat_deg,
                r.lon_deg,
                r.h_m,
                r.roll_deg,
                r.pitch_deg,
                r.heading_deg,
            ];
            let sd = r.sd.unwrap_or(cfg.default_sd);
            if vals.iter().any(|x| !x.is_finite())
                || sd.iter().any(|s| !(s.is_finite() && *s > 0.0))
                || nodes.last().is_some_and(|n: &Node| !(r.t > n.t))
            {
                continue;
            }
            let (roll, pitch, heading) = (
                r.roll_deg.to_radians(),
                r.pitch_deg.to_radians(),
                r.heading_deg.to_radians(),
            );
            let (c_bn, pos) = body_in(&tangent, r);
            nodes.push(Node {
                t: r.t,
                lat: r.lat_deg,
                lon: r.lon_deg,
                pos,
                q: UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c_bn)),
                roll,
                pitch,
                heading,
                sd: [
                    sd[0],
                    sd[1],
                    sd[2],
                    sd[3].to_radians(),
                    sd[4].to_radians(),
                    sd[5].to_radians(),
                ],
            });
        }
        if nodes.is_empty() {
            return Err(TrackError::Empty);
        }
        Ok(GpsInsTrack {
            tangent,
            dropped: records.len() - nodes.len(),
            nodes,
            cfg,
        })
    }

    /// How many records [`in_frame`](Self::in_frame) left out.
    pub fn dropped(&self) -> usize {
        self.dropped
    }

    /// The median time between consecutive records (s); 0 for a single record.
    pub fn median_interval(&self) -> f64 {
        let mut d: Vec<f64> = self.nodes.windows(2).map(|w| w[1].t - w[0].t).collect();
        if d.is_empty() {
            return 0.0;
        }
        let mid = d.len() / 2;
        *d.select_nth_unstable_by(mid, f64::total_cmp).1
    }

    /// n: the NED tangent frame at the first record.
    pub fn tangent(&self) -> Tangent {
        self.tangent
    }

    pub fn config(&self) -> &TrackConfig {
        &self.cfg
    }

    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// First and last record time.
    pub fn span(&self) -> (f64, f64) {
        (self.nodes[0].t, self.nodes[self.nodes.len() - 1].t)
    }

    /// The solution at `t`; None outside the records or inside a gap longer than
    /// `max_gap_s`.
    pub fn at(&self, t: f64) -> Option<NavSample> {
        let n = &self.nodes;
        if !t.is_finite() || t < n[0].t || t > n[n.len() - 1].t {
            return None;
        }
        if n.len() == 1 {
            let a = &n[0];
            return Some(self.sample(t, a.pos, a.q, a.lat, a.lon, a.roll, a.pitch, a.sd, [0.0; 6]));
        }
        let mut i = (n.partition_point(|x| x.t <= t).max(1) - 1).min(n.len() - 2);
        if t == n[i].t && i >= 1 && n[i + 1].t - n[i].t > self.cfg.max_gap_s {
            i -= 1; // at a record that a gap follows: the interval before it has it too
        }
        let (a, b) = (&n[i], &n[i + 1]);
        let h = b.t - a.t;
        if h > self.cfg.max_gap_s {
            return None;
        }
        let u = ((t - a.t) / h).clamp(0.0, 1.0);
        let gap_ok = |j: usize, k: usize| n[k].t - n[j].t <= self.cfg.max_gap_s;
        // Hermite basis; tangents as weights over the nodes so that the interpolated
        // value is Σ w_j p_j and its error variance follows from the weights.
        let (u2, u3) = (u * u, u * u * u);
        let h00 = 2.0 * u3 - 3.0 * u2 + 1.0;
        let h10 = u3 - 2.0 * u2 + u;
        let h01 = -2.0 * u3 + 3.0 * u2;
        let h11 = u3 - u2;
        // weights over nodes i−1, i, i+1, i+2
        let mut w = [0.0; 4];
        w[1] += h00;
        w[2] += h01;
        // m_i·h
        if i >= 1 && gap_ok(i - 1, i) {
            let d = h / (b.t - n[i - 1].t);
            w[2] += h10 * d;
            w[0] -= h10 * d;
        } else {
            w[2] += h10;
            w[1] -= h10;
        }
        // m_{i+1}·h
        if i + 2 < n.len() && gap_ok(i + 1, i + 2) {
            let d = h / (n[i + 2].t - a.t);
            w[3] += h11 * d;
            w[1] -= h11 * d;
        } else {
            w[2] += h11;
            w[1] -= h11;
        }
        let idx = |k: usize| -> Option<usize> {
            let j = i as isize - 1 + k as isize;
            (j >= 0 && (j as usize) < n.len()).then_some(j as usize)
        };
        let mut pos = Vector3::zeros();
        let mut sd = [0.0; 6];
        for k in 0..4 {
            if w[k] != 0.0 {
                pos += n[idx(k).expect("weights only on existing nodes")].pos * w[k];
            }
        }
        let model = self.cfg.error_model;
        for c in 0..3 {
            let mut var = 0.0;
            for ka in 0..4 {
                let Some(ja) = idx(ka).filter(|_| w[ka] != 0.0) else {
                    continue;
                };
                for kb in 0..4 {
                    let Some(jb) = idx(kb).filter(|_| w[kb] != 0.0) else {
                        continue;
                    };
                    var += w[ka]
                        * w[kb]
                        * n[ja].sd[c]
                        * n[jb].sd[c]
                        * model.correlation(n[ja].t - n[jb].t);
                }
            }
            sd[c] = var.max(0.0).sqrt();
        }
        let rho = model.correlation(h);
        let mut interp = [0.0; 6];
        let around = i >= 1 && i + 2 < n.len() && gap_ok(i - 1, i) && gap_ok(i + 1, i + 2);
        for c in 3..6 {
            let (sa, sb) = (a.sd[c], b.sd[c]);
            let var =
                (1.0 - u).powi(2) * sa * sa + u * u * sb * sb + 2.0 * u * (1.0 - u) * rho * sa * sb;
            if around {
                let ang = |x: &Node| match c {
                    3 => x.roll,
                    4 => x.pitch,
                    _ => x.heading,
                };
                // the change of the angular rate across the interval, times its length:
                // the second difference for even spacing, and no kink where the records
                // are merely uneven (a record missing)
                let rate = |p: &Node, q: &Node| wrap_pi(ang(q) - ang(p)) / (q.t - p.t);
                let (hp, hn) = (a.t - n[i - 1].t, n[i + 2].t - b.t);
                let d2 = h * (rate(b, &n[i + 2]) - rate(&n[i - 1], a));
                let noise = h
                    * ((n[i - 1].sd[c].powi(2) + sa * sa) / (hp * hp)
                        + (sb * sb + n[i + 2].sd[c].powi(2)) / (hn * hn))
                        .sqrt();
                if d2.abs() > 3.0 * noise {
                    interp[c] = u * (1.0 - u) * d2.abs();
                }
            }
            sd[c] = (var.max(0.0) + interp[c] * interp[c]).sqrt();
        }
        let qb = if a.q.coords.dot(&b.q.coords) < 0.0 {
            UnitQuaternion::new_unchecked(-b.q.into_inner())
        } else {
            b.q
        };
        let q =
            a.q.try_slerp(&qb, u, 1e-12)
                .unwrap_or(if u < 0.5 { a.q } else { qb });
        let mut dlon = b.lon - a.lon;
        if dlon > 180.0 {
            dlon -= 360.0;
        } else if dlon < -180.0 {
            dlon += 360.0;
        }
        Some(self.sample(
            t,
            pos,
            q,
            a.lat + u * (b.lat - a.lat),
            a.lon + u * dlon,
            wrap_pi(a.roll + u * wrap_pi(b.roll - a.roll)),
            a.pitch + u * (b.pitch - a.pitch),
            sd,
            interp,
        ))
    }

    #[allow(clippy::too_many_arguments)]
    fn sample(
        &self,
        t: f64,
        pos: Vector3<f64>,
        q: UnitQuaternion<f64>,
        lat: f64,
        lon: f64,
        roll: f64,
        pitch: f64,
        sigma: [f64; 6],
        sigma_interp: [f64; 6],
    ) -> NavSample {
        NavSample {
            t,
            rot_bn: q.to_rotation_matrix().into_inner(),
            pos,
            rot_ln: self.tangent.rot_local_to_tangent(lat, lon),
            roll,
            pitch,
            sigma,
            sigma_interp,
        }
    }
}

fn wrap_pi(a: f64) -> f64 {
    let w = (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    if w.is_finite() { w } else { a }
}
