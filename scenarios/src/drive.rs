//! What the driver is asked to do: a named or CSV cycle, or scripted segments; and the road's
//! grade over time or distance. [`DriveSource`] is queried once a tick and allocates nothing.

use plant_rt::driver::{DriverParams, Pedals};
use plant_rt::engine::interpolate;

use crate::cycles::DriveCycle;
use crate::direct::DriverInput;

/// One scripted segment.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Segment {
    /// Accelerator floored until `until_m_s` or for `duration_s` (the first reached).
    FullAccelerator {
        /// Speed that ends the segment.
        until_m_s: Option<f64>,
        /// Time that ends the segment.
        duration_s: Option<f64>,
    },
    /// Track a constant speed for `duration_s`.
    Hold {
        /// Target.
        speed_m_s: f64,
        /// Length.
        duration_s: f64,
    },
    /// Track a target falling at `decel_m_s2` to standstill; ends when the vehicle has stopped.
    Brake {
        /// Deceleration of the target.
        decel_m_s2: f64,
    },
    /// Stand still (target 0) for `duration_s`.
    Idle {
        /// Length.
        duration_s: f64,
    },
    /// The ignition off for `duration_s` (the driver stands still, as in `Idle`), then on
    /// again: the emulated devices shut down, sleep and power up (`CanLoop::set_ignition`).
    KeyOff {
        /// Length.
        duration_s: f64,
    },
}

/// The speed below which a braking segment counts as stopped.
pub const STOPPED_M_S: f64 = 0.1;
/// The highest speed a braking segment's time bound allows for (150 km/h).
const BRAKE_BOUND_FROM_M_S: f64 = 150.0 / 3.6;
/// Extra time a braking segment may take beyond its target ramp.
const BRAKE_SETTLE_S: f64 = 10.0;

impl Segment {
    fn bound_s(&self) -> Option<f64> {
        match *self {
            Segment::FullAccelerator { duration_s, .. } => duration_s,
            Segment::Hold { duration_s, .. }
            | Segment::Idle { duration_s }
            | Segment::KeyOff { duration_s } => Some(duration_s),
            Segment::Brake { decel_m_s2 } => {
                Some(BRAKE_BOUND_FROM_M_S / decel_m_s2 + BRAKE_SETTLE_S)
            }
        }
    }
}

/// What the drive is.
#[derive(Clone, Debug, PartialEq)]
pub enum DriveKind {
    /// A cycle (named or from CSV).
    Cycle(DriveCycle),
    /// Scripted segments, in order.
    Segments(Vec<Segment>),
}

/// Grade profile axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GradeOver {
    /// Over simulated time, s.
    Time,
    /// Over distance driven, m.
    Distance,
}

/// Grade, percent, piecewise linear over time or distance, held at the ends.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Grade {
    /// Axis.
    pub over: GradeOver,
    /// Breakpoints (s or m), increasing.
    pub x: Vec<f64>,
    /// Grade at each breakpoint, percent.
    pub grade_pct: Vec<f64>,
}

/// `[drive]`, validated.
#[derive(Clone, Debug, PartialEq)]
pub struct Drive {
    /// Name for reports (the cycle's name, the CSV file, or "segments").
    pub name: String,
    /// What the driver follows.
    pub kind: DriveKind,
    /// Road grade (None: flat).
    pub grade: Option<Grade>,
    /// Where the file's first `key_off` segment is (what refusals name); `None` without one.
    pub key_off_pos: Option<crate::scenario::Pos>,
}

impl Drive {
    /// The longest the drive can last (None when a segment has no time bound).
    pub fn duration_bound_s(&self) -> Option<f64> {
        match &self.kind {
            DriveKind::Cycle(c) => Some(c.duration_s()),
            DriveKind::Segments(segs) => segs.iter().map(Segment::bound_s).sum(),
        }
    }

    /// The number of `key_off` segments (each ends in a key-on).
    pub fn key_off_count(&self) -> usize {
        match &self.kind {
            DriveKind::Cycle(_) => 0,
            DriveKind::Segments(segs) => segs
                .iter()
                .filter(|s| matches!(s, Segment::KeyOff { .. }))
                .count(),
        }
    }

    /// The cycle, when the drive is one.
    pub fn cycle(&self) -> Option<&DriveCycle> {
        match &self.kind {
            DriveKind::Cycle(c) => Some(c),
            DriveKind::Segments(_) => None,
        }
    }

    /// A fresh source at t = 0.
    pub fn source(&self) -> DriveSource<'_> {
        DriveSource {
            drive: self,
            preview_s: DriverParams::default().preview_s,
            segment: 0,
            segment_start_s: 0.0,
            segment_v0_m_s: 0.0,
        }
    }
}

/// One tick's ask of the driver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriveTick {
    /// The driver's input.
    pub input: DriverInput,
    /// The target speed (NaN when the accelerator is floored and there is none).
    pub target_m_s: f64,
    /// The drive is over (every segment done, or the cycle's end passed).
    pub finished: bool,
    /// The ignition is on (off in a `key_off` segment).
    pub ignition: bool,
}

/// Stateful reader of a [`Drive`]; no allocation per tick.
#[derive(Clone, Debug)]
pub struct DriveSource<'a> {
    drive: &'a Drive,
    preview_s: f64,
    segment: usize,
    segment_start_s: f64,
    segment_v0_m_s: f64,
}

impl DriveSource<'_> {
    /// What the driver does at `t_s` with the vehicle at `speed_m_s`.
    pub fn tick(&mut self, t_s: f64, speed_m_s: f64) -> DriveTick {
        match &self.drive.kind {
            DriveKind::Cycle(c) => {
                let target = c.speed_m_s(t_s);
                DriveTick {
                    input: DriverInput::Track {
                        target_m_s: target,
                        target_ahead_m_s: c.speed_m_s(t_s + self.preview_s),
                    },
                    target_m_s: target,
                    finished: t_s >= c.duration_s(),
                    ignition: true,
                }
            }
            DriveKind::Segments(segs) => {
                while let Some(seg) = segs.get(self.segment) {
                    if !self.done(seg, t_s, speed_m_s) {
                        break;
                    }
                    self.segment += 1;
                    self.segment_start_s = t_s;
                    self.segment_v0_m_s = speed_m_s.max(0.0);
                }
                let Some(seg) = segs.get(self.segment) else {
                    return DriveTick {
                        input: track(0.0, 0.0),
                        target_m_s: 0.0,
                        finished: true,
                        ignition: true,
                    };
                };
                let elapsed = t_s - self.segment_start_s;
                let (input, target) = match *seg {
                    Segment::FullAccelerator { .. } => (
                        DriverInput::Pedals(Pedals {
                            accelerator: 1.0,
                            brake: 0.0,
                        }),
                        f64::NAN,
                    ),
                    Segment::Hold { speed_m_s: v, .. } => (track(v, v), v),
                    Segment::Idle { .. } | Segment::KeyOff { .. } => (track(0.0, 0.0), 0.0),
                    Segment::Brake { decel_m_s2 } => {
                        let v = (self.segment_v0_m_s - decel_m_s2 * elapsed).max(0.0);
                        let ahead = (v - decel_m_s2 * self.preview_s).max(0.0);
                        (track(v, ahead), v)
                    }
                };
                DriveTick {
                    input,
                    target_m_s: target,
                    finished: false,
                    ignition: !matches!(seg, Segment::KeyOff { .. }),
                }
            }
        }
    }

    fn done(&self, seg: &Segment, t_s: f64, speed_m_s: f64) -> bool {
        let elapsed = t_s - self.segment_start_s;
        match *seg {
            Segment::FullAccelerator {
                until_m_s,
                duration_s,
            } => {
                until_m_s.is_some_and(|v| speed_m_s >= v)
                    || duration_s.is_some_and(|d| elapsed >= d)
            }
            Segment::Hold { duration_s, .. }
            | Segment::Idle { duration_s }
            | Segment::KeyOff { duration_s } => elapsed >= duration_s,
            Segment::Brake { decel_m_s2 } => {
                let ramp_done = elapsed >= self.segment_v0_m_s / decel_m_s2;
                (ramp_done && speed_m_s.abs() < STOPPED_M_S)
                    || elapsed >= self.segment_v0_m_s / decel_m_s2 + BRAKE_SETTLE_S
            }
        }
    }

    /// Grade at `t_s` after `distance_m`, percent.
    pub fn grade_pct(&self, t_s: f64, distance_m: f64) -> f64 {
        match &self.drive.grade {
            None => 0.0,
            Some(g) => {
                let x = match g.over {
                    GradeOver::Time => t_s,
                    GradeOver::Distance => distance_m,
                };
                interpolate(&g.x, &g.grade_pct, x)
            }
        }
    }
}

fn track(now: f64, ahead: f64) -> DriverInput {
    DriverInput::Track {
        target_m_s: now,
        target_ahead_m_s: ahead,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn segments(segs: Vec<Segment>) -> Drive {
        Drive {
            name: "segments".into(),
            kind: DriveKind::Segments(segs),
            grade: Some(Grade {
                over: GradeOver::Distance,
                x: vec![0.0, 100.0],
                grade_pct: vec![0.0, 10.0],
            }),
            key_off_pos: None,
        }
    }

    #[test]
    fn segments_advance_on_speed_and_time() {
        let d = segments(vec![
            Segment::FullAccelerator {
                until_m_s: Some(10.0),
                duration_s: None,
            },
            Segment::Hold {
                speed_m_s: 10.0,
                duration_s: 5.0,
            },
            Segment::Brake { decel_m_s2: 2.0 },
            Segment::Idle { duration_s: 1.0 },
        ]);
        let mut src = d.source();
        assert!(matches!(src.tick(0.0, 0.0).input, DriverInput::Pedals(_)));
        let t = src.tick(3.0, 10.0);
        assert_eq!(t.target_m_s, 10.0, "until_kmh reached: hold");
        assert_eq!(src.tick(7.9, 10.0).target_m_s, 10.0);
        let b = src.tick(8.0, 10.0);
        assert_eq!(b.target_m_s, 10.0, "brake starts from the speed it finds");
        assert!((src.tick(10.0, 6.0).target_m_s - 6.0).abs() < 1e-12);
        assert_eq!(src.tick(13.0, 0.05).target_m_s, 0.0, "stopped: idle");
        assert!(!src.tick(13.5, 0.0).finished);
        assert!(src.tick(14.0, 0.0).finished);
        assert_eq!(src.grade_pct(0.0, 50.0), 5.0);
        assert_eq!(src.grade_pct(0.0, 500.0), 10.0);
    }

    #[test]
    fn duration_bound_needs_every_segment_bounded() {
        let unbounded = segments(vec![Segment::FullAccelerator {
            until_m_s: Some(10.0),
            duration_s: None,
        }]);
        assert_eq!(unbounded.duration_bound_s(), None);
        let bounded = segments(vec![
            Segment::FullAccelerator {
                until_m_s: Some(10.0),
                duration_s: Some(30.0),
            },
            Segment::Idle { duration_s: 2.0 },
        ]);
        assert_eq!(bounded.duration_bound_s(), Some(32.0));
    }
}
