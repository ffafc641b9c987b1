//! The estimate that goes with the square-root factor: calibration and the window of
//! epoch poses, with the ⊞/⊟ of the error state laid out by [`crate::layout`].

use crate::calib::StereoCalibration;
use crate::camera::{CameraModel, Intrinsics, NI};
use crate::layout::{BASELINE, CALIB, CALIB_DIM, LEFT, RIGHT, ROT_RL, WINDOW, pose};
use crate::pose::Pose;
use crate::so3;
use crate::srif::StateVec;
use nalgebra::Vector3;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Slot {
    pub epoch: u32,
    pub pose: Pose,
    /// A datum pose (the run's first, or the first after a break in the chain of
    /// measurements): never moved, its columns never touched.
    pub fixed: bool,
}

#[derive(Clone, Debug)]
pub struct State<C: CameraModel> {
    pub cal: StereoCalibration<C>,
    /// Oldest first; `slots[i]` lives in the columns of `layout::pose(i)`.
    pub slots: heapless::Vec<Slot, WINDOW>,
}

/// a ⊟ b over the calibration block alone (layout order, internal units).
pub fn calib_difference<C: CameraModel>(
    a: &StereoCalibration<C>,
    b: &StereoCalibration<C>,
) -> [f64; CALIB_DIM] {
    let d = State::new(a.clone()).minus(&State::new(b.clone()));
    core::array::from_fn(|i| d[CALIB + i])
}

impl<C: CameraModel> State<C> {
    pub fn new(cal: StereoCalibration<C>) -> Self {
        State {
            cal,
            slots: heapless::Vec::new(),
        }
    }

    pub fn slot_of(&self, epoch: u32) -> Option<usize> {
        self.slots.iter().position(|s| s.epoch == epoch)
    }

    /// The slot of `first` when the m epochs from it are in consecutive slots.
    pub fn slots_of(&self, first: u32, m: usize) -> Option<usize> {
        let s0 = self.slot_of(first)?;
        let ok = (0..m).all(|j| {
            self.slots
                .get(s0 + j)
                .is_some_and(|s| s.epoch as usize == first as usize + j)
        });
        ok.then_some(s0)
    }

    /// The pose and whether it is the datum of each slot (identity past the newest).
    pub fn window(&self) -> ([Pose; WINDOW], [bool; WINDOW]) {
        let slot = |j: usize| self.slots.get(j);
        (
            core::array::from_fn(|j| slot(j).map_or(Pose::identity(), |s| s.pose)),
            core::array::from_fn(|j| slot(j).is_some_and(|s| s.fixed)),
        )
    }

    /// x ← x ⊞ δ.
    pub fn retract(&mut self, d: &StateVec) {
        for (i, s) in self.slots.iter_mut().enumerate() {
            if s.fixed {
                continue;
            }
            let c = pose(i);
            s.pose.rot =
                so3::orthonormalize(&(s.pose.rot * so3::exp(&d.fixed_rows::<3>(c).into())));
            s.pose.pos += d.fixed_rows::<3>(c + 3);
        }
        self.cal.left.retract(&d.fixed_rows::<NI>(LEFT).into());
        self.cal.right.retract(&d.fixed_rows::<NI>(RIGHT).into());
        self.cal.baseline.y += d[BASELINE];
        self.cal.baseline.z += d[BASELINE + 1];
        self.cal.rot_rl =
            so3::orthonormalize(&(self.cal.rot_rl * so3::exp(&d.fixed_rows::<3>(ROT_RL).into())));
    }

    /// self ⊟ other (same slots).
    pub fn minus(&self, other: &Self) -> StateVec {
        let mut d = StateVec::zeros();
        for (i, (a, b)) in self.slots.iter().zip(other.slots.iter()).enumerate() {
            let c = pose(i);
            d.fixed_rows_mut::<3>(c)
                .copy_from(&so3::log(&(b.pose.rot.transpose() * a.pose.rot)));
            d.fixed_rows_mut::<3>(c + 3)
                .copy_from(&(a.pose.pos - b.pose.pos));
        }
        let dl: Intrinsics = self.cal.left.params() - other.cal.left.params();
        let dr: Intrinsics = self.cal.right.params() - other.cal.right.params();
        d.fixed_rows_mut::<NI>(LEFT).copy_from(&dl);
        d.fixed_rows_mut::<NI>(RIGHT).copy_from(&dr);
        let db: Vector3<f64> = self.cal.baseline - other.cal.baseline;
        d[BASELINE] = db.y;
        d[BASELINE + 1] = db.z;
        let dr = so3::log(&(other.cal.rot_rl.transpose() * self.cal.rot_rl));
        d.fixed_rows_mut::<3>(ROT_RL).copy_from(&dr);
        d
    }
}
