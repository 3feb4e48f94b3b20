//! Simulated people: the therapist's arm (passive impedance, delayed voluntary correction,
//! postural sway) and the patient's pushes on the slave. No plant dynamics here.

use crate::error::{LarError, Result, non_negative, positive};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

pub use crate::model::Msd;

/// A voluntary correction: after a reflex delay the therapist pushes back towards the zero
/// position with a corrective stiffness acting on the *delayed* position error,
/// `f_vol(t) = −K_v · y(t − τ)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VoluntaryCorrection {
    pub stiffness_n_m: f64,
    pub delay_s: f64,
}

/// Postural sway: a band-limited random force (Ornstein-Uhlenbeck, stationary rms `rms_n`,
/// corner frequency `corner_hz`) that the therapist adds while holding the zero position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PosturalSway {
    pub rms_n: f64,
    pub corner_hz: f64,
}

/// The simulated therapist: the active part of the force they apply (voluntary correction plus
/// sway). The passive impedance is part of the coupled plant [`super::HandOnHandle`], because
/// the hand moves rigidly with the handle.
#[derive(Debug, Clone)]
pub struct Therapist {
    pub arm: Msd,
    pub voluntary: Option<VoluntaryCorrection>,
    pub sway: PosturalSway,
    dt_s: f64,
    /// Past positions relative to zero, newest at the back; length = delay in steps + 1.
    history_m: VecDeque<f64>,
    sway_n: f64,
    rng: ChaCha8Rng,
}

impl Therapist {
    /// `dt_s` is the step at which [`Therapist::step`] will be called (the delay line needs it).
    pub fn new(
        arm: Msd,
        voluntary: Option<VoluntaryCorrection>,
        sway: PosturalSway,
        dt_s: f64,
        rng: ChaCha8Rng,
    ) -> Result<Self> {
        positive("therapist.dt_s", dt_s)?;
        non_negative("therapist.sway.rms_n", sway.rms_n)?;
        positive("therapist.sway.corner_hz", sway.corner_hz)?;
        let delay_steps = match voluntary {
            Some(v) => {
                non_negative("therapist.voluntary.stiffness_n_m", v.stiffness_n_m)?;
                non_negative("therapist.voluntary.delay_s", v.delay_s)?;
                if v.delay_s > 10.0 {
                    return Err(LarError::invalid(
                        "therapist.voluntary.delay_s",
                        format!("must be <= 10 s, got {}", v.delay_s),
                    ));
                }
                (v.delay_s / dt_s).round() as usize
            }
            None => 0,
        };
        Ok(Self {
            arm,
            voluntary,
            sway,
            dt_s,
            history_m: std::iter::repeat_n(0.0, delay_steps + 1).collect(),
            sway_n: 0.0,
            rng,
        })
    }

    /// Advance one step: record the current position error `y_m` (relative to zero) and update
    /// the sway force.
    pub fn step(&mut self, y_m: f64) {
        self.history_m.pop_front();
        self.history_m.push_back(y_m);
        let tau_s = 1.0 / (2.0 * std::f64::consts::PI * self.sway.corner_hz);
        let decay = (-self.dt_s / tau_s).exp();
        let w: f64 = StandardNormal.sample(&mut self.rng);
        self.sway_n = self.sway_n * decay + self.sway.rms_n * (1.0 - decay * decay).sqrt() * w;
    }

    /// The voluntary force `−K_v · y(t − τ)` the therapist applies now, N.
    pub fn voluntary_force_n(&self) -> f64 {
        match (self.voluntary, self.history_m.front()) {
            (Some(v), Some(&delayed_m)) => -v.stiffness_n_m * delayed_m,
            _ => 0.0,
        }
    }

    /// Everything the therapist adds to the passive impedance force: voluntary correction and
    /// sway, N (positive along the axis).
    pub fn active_force_n(&self) -> f64 {
        self.voluntary_force_n() + self.sway_n
    }
}

/// One push: a raised-cosine rise to `amplitude_n`, a hold, a raised-cosine release.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Push {
    pub onset_s: f64,
    pub amplitude_n: f64,
    pub rise_s: f64,
    pub hold_s: f64,
    pub fall_s: f64,
}

impl Push {
    pub fn force_n(&self, t_s: f64) -> f64 {
        let s = t_s - self.onset_s;
        let smooth = |u: f64| 0.5 * (1.0 - (std::f64::consts::PI * u.clamp(0.0, 1.0)).cos());
        if s <= 0.0 {
            0.0
        } else if s < self.rise_s {
            self.amplitude_n * smooth(s / self.rise_s)
        } else if s < self.rise_s + self.hold_s {
            self.amplitude_n
        } else {
            let u = (s - self.rise_s - self.hold_s) / self.fall_s;
            self.amplitude_n * (1.0 - smooth(u))
        }
    }

    pub fn end_s(&self) -> f64 {
        self.onset_s + self.rise_s + self.hold_s + self.fall_s
    }
}

/// A patient's pushes on one axis, sorted by onset and non-overlapping.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PushSchedule {
    pub pushes: Vec<Push>,
}

impl PushSchedule {
    /// The screwdriving task of 3.5.1: `pushes_per_min` ∈ [20, 26] drawn once, jittered
    /// intervals, amplitudes in `amplitude_n`, rises of 100–400 ms, holds of 0.3–0.8 s,
    /// releases of 150–350 ms; the first push starts after `lead_in_s`.
    pub fn screwdriving(
        duration_s: f64,
        lead_in_s: f64,
        amplitude_n: (f64, f64),
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let per_min = rng.random_range(20.0..=26.0);
        let period_s = 60.0 / per_min;
        let mut pushes = Vec::new();
        let mut t = lead_in_s + rng.random_range(0.0..0.5);
        loop {
            let push = Push {
                onset_s: t,
                amplitude_n: rng.random_range(amplitude_n.0..=amplitude_n.1),
                rise_s: rng.random_range(0.1..=0.4),
                hold_s: rng.random_range(0.3..=0.8),
                fall_s: rng.random_range(0.15..=0.35),
            };
            if push.end_s() > duration_s {
                break;
            }
            pushes.push(push);
            let gap = period_s * rng.random_range(0.8..=1.2);
            t = (t + gap).max(push.end_s() + 0.3);
        }
        Self { pushes }
    }

    /// The peg-in-hole task of 4.3, returned as `(x, y)`: one repetition every 5–7 s, each a Y
    /// wiggle for alignment (2–4 alternating lateral pulses of 1.5–4 N, 80–150 ms rises)
    /// followed, once aligned, by an X insertion push of `x_amplitude_n` (150–400 ms rise,
    /// 0.6–1.2 s hold); the first repetition starts after `lead_in_s`.
    pub fn peg_in_hole(
        duration_s: f64,
        lead_in_s: f64,
        x_amplitude_n: (f64, f64),
        rng: &mut ChaCha8Rng,
    ) -> (Self, Self) {
        let (mut xs, mut ys) = (Vec::new(), Vec::new());
        let mut t = lead_in_s + rng.random_range(0.0..0.5);
        loop {
            let mut rep_y = Vec::new();
            let mut ty = t;
            let mut sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            for _ in 0..rng.random_range(2..=4) {
                let p = Push {
                    onset_s: ty,
                    amplitude_n: sign * rng.random_range(1.5..=4.0),
                    rise_s: rng.random_range(0.08..=0.15),
                    hold_s: rng.random_range(0.0..=0.1),
                    fall_s: rng.random_range(0.08..=0.15),
                };
                ty = p.end_s() + rng.random_range(0.05..=0.15);
                sign = -sign;
                rep_y.push(p);
            }
            let x = Push {
                onset_s: ty + rng.random_range(0.2..=0.5),
                amplitude_n: rng.random_range(x_amplitude_n.0..=x_amplitude_n.1),
                rise_s: rng.random_range(0.15..=0.4),
                hold_s: rng.random_range(0.6..=1.2),
                fall_s: rng.random_range(0.2..=0.4),
            };
            if x.end_s() > duration_s {
                break;
            }
            ys.extend(rep_y);
            xs.push(x);
            t += rng.random_range(5.0..=7.0);
            t = t.max(x.end_s() + 0.5);
        }
        (Self { pushes: xs }, Self { pushes: ys })
    }

    /// Push force at `t_s` (the sum of the pushes active then), N.
    pub fn force_n(&self, t_s: f64) -> f64 {
        // Pushes are sorted and few (tens); a linear scan from the first that may be active is
        // cheap enough at 10 kHz.
        let first = self.pushes.partition_point(|p| p.end_s() < t_s);
        self.pushes[first..]
            .iter()
            .take_while(|p| p.onset_s < t_s)
            .map(|p| p.force_n(t_s))
            .sum()
    }

    pub fn onsets_s(&self) -> Vec<f64> {
        self.pushes.iter().map(|p| p.onset_s).collect()
    }
}

/// The patient on one axis of the slave: a force source (the pushes) plus the damping of the
/// patient's own arm on the tool, `f_p = push(t) − B_p · ẏ_s`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PatientAxis {
    pub schedule: PushSchedule,
    pub damping_n_s_m: f64,
}

impl PatientAxis {
    /// Force applied by the patient on the slave's end-effector, N.
    pub fn force_on_slave_n(&self, t_s: f64, slave_velocity_m_s: f64) -> f64 {
        self.schedule.force_n(t_s) - self.damping_n_s_m * slave_velocity_m_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::component_rng;

    #[test]
    fn push_profile_is_continuous_and_bounded() {
        let p = Push {
            onset_s: 1.0,
            amplitude_n: 10.0,
            rise_s: 0.2,
            hold_s: 0.5,
            fall_s: 0.3,
        };
        assert_eq!(p.force_n(0.9), 0.0);
        assert!((p.force_n(1.1) - 5.0).abs() < 1e-9);
        assert_eq!(p.force_n(1.5), 10.0);
        assert!((p.force_n(1.85) - 5.0).abs() < 1e-9);
        assert_eq!(p.force_n(2.5), 0.0);
    }

    #[test]
    fn screwdriving_rate_matches_the_task() {
        for seed in 0..5 {
            let mut rng = component_rng(seed, 1);
            let s = PushSchedule::screwdriving(60.0, 2.0, (3.0, 15.0), &mut rng);
            let n = s.pushes.len();
            assert!((17..=27).contains(&n), "seed {seed}: {n} pushes in 60 s");
            for w in s.pushes.windows(2) {
                assert!(w[1].onset_s > w[0].end_s());
            }
        }
    }

    #[test]
    fn voluntary_force_acts_on_the_delayed_position() {
        let v = VoluntaryCorrection {
            stiffness_n_m: 100.0,
            delay_s: 0.003,
        };
        let sway = PosturalSway {
            rms_n: 0.0,
            corner_hz: 1.0,
        };
        let mut th = Therapist::new(
            Msd::table_3_1_average(),
            Some(v),
            sway,
            0.001,
            component_rng(0, 0),
        )
        .expect("valid therapist");
        for (i, expect) in [0.0, 0.0, 0.0, -1.0, -2.0].iter().enumerate() {
            th.step(0.01 * (i as f64 + 1.0));
            assert!((th.voluntary_force_n() - expect).abs() < 1e-12, "step {i}");
        }
    }
}
