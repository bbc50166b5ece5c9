//! A synthetic but nontrivial floating-point world for executive tests, until the plant model
//! lands: a nonlinear longitudinal vehicle stepped with RK4 every tick, a 10 ms speed controller
//! that sends a "frame" through an SPSC ring, and a 100 ms "BMS" that drains the ring and
//! updates a current limit. Every part of the state feeds the per-tick hash.

#![allow(dead_code)]

use plant_rt::executive::{spsc_ring, Fnv1a, RingReceiver, RingSender, StateHash, Task};

/// Step of the synthetic plant, s (one 1 ms tick).
pub const DT_S: f64 = 1e-3;

/// The synthetic world.
pub struct SynthWorld {
    /// Input: scales the speed profile (change it by one ulp and the run must differ).
    pub profile_gain: f64,
    pub pos_m: f64,
    pub speed_m_s: f64,
    pub soc: f64,
    pub temp_c: f64,
    pub throttle: f64,
    pub integral: f64,
    pub current_limit_a: f64,
    pub frames_sent: u64,
    pub frames_received: u64,
    pub last_frame: [u8; 8],
    pub tx: RingSender<[u8; 8]>,
    pub rx: RingReceiver<[u8; 8]>,
}

impl SynthWorld {
    /// A world at rest with this profile gain.
    pub fn new(profile_gain: f64) -> Self {
        let (tx, rx) = spsc_ring(64);
        Self {
            profile_gain,
            pos_m: 0.0,
            speed_m_s: 0.0,
            soc: 0.7,
            temp_c: 25.0,
            throttle: 0.0,
            integral: 0.0,
            current_limit_a: 125.0,
            frames_sent: 0,
            frames_received: 0,
            last_frame: [0; 8],
            tx,
            rx,
        }
    }
}

impl StateHash for SynthWorld {
    fn hash_state(&self, h: &mut Fnv1a) {
        for v in [
            self.profile_gain,
            self.pos_m,
            self.speed_m_s,
            self.soc,
            self.temp_c,
            self.throttle,
            self.integral,
            self.current_limit_a,
        ] {
            h.write_f64_bits(v);
        }
        self.frames_sent.hash_state(h);
        self.frames_received.hash_state(h);
        h.write_bytes(&self.last_frame);
    }
}

/// Plant: d(pos)/dt = v, m dv/dt = F(throttle, v) - drag - grade(pos), RK4, plus battery and
/// thermal states (exp, sqrt, sin, powf: enough to expose any reordering of operations).
pub struct Plant;

fn accel(pos_m: f64, v: f64, throttle: f64, limit_a: f64) -> f64 {
    let mass_kg = 5000.0;
    let force_n = throttle * 16_000.0 * (1.0 - (-limit_a / 80.0).exp()) / (1.0 + 0.02 * v.abs());
    let drag_n = 0.5 * 1.2 * 0.6 * 6.0 * v * v.abs() + 0.012 * mass_kg * 9.81 * (v / 0.1).tanh();
    let grade_n = mass_kg * 9.81 * 0.03 * (pos_m / 150.0).sin();
    (force_n - drag_n - grade_n) / mass_kg
}

impl Task<SynthWorld> for Plant {
    fn name(&self) -> &str {
        "synthetic-plant"
    }
    fn step(&mut self, _tick: u64, w: &mut SynthWorld) {
        let (x, v, u, lim) = (w.pos_m, w.speed_m_s, w.throttle, w.current_limit_a);
        let k1x = v;
        let k1v = accel(x, v, u, lim);
        let k2x = v + 0.5 * DT_S * k1v;
        let k2v = accel(x + 0.5 * DT_S * k1x, k2x, u, lim);
        let k3x = v + 0.5 * DT_S * k2v;
        let k3v = accel(x + 0.5 * DT_S * k2x, k3x, u, lim);
        let k4x = v + DT_S * k3v;
        let k4v = accel(x + DT_S * k3x, k4x, u, lim);
        w.pos_m += DT_S / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
        w.speed_m_s += DT_S / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        let current_a = u.abs().powf(1.3) * 120.0 - 3.0;
        w.soc -= current_a * DT_S / (15.0 * 3600.0);
        let heat = current_a * current_a * 0.46 / 40_000.0;
        w.temp_c += DT_S * (heat - (w.temp_c - 25.0) / 600.0).clamp(-1.0, 1.0);
    }
}

/// Controller: 10 ms PI on a smooth speed profile, phase 3; sends the throttle as a frame.
pub struct Controller;

impl Task<SynthWorld> for Controller {
    fn name(&self) -> &str {
        "synthetic-controller"
    }
    fn period_ticks(&self) -> u32 {
        10
    }
    fn phase_ticks(&self) -> u32 {
        3
    }
    fn step(&mut self, tick: u64, w: &mut SynthWorld) {
        let t_s = tick as f64 * DT_S;
        let target_m_s =
            w.profile_gain * 14.0 * (1.0 - (std::f64::consts::TAU * t_s / 60.0).cos()).sqrt();
        let err = target_m_s - w.speed_m_s;
        w.integral = (w.integral + err * 0.01).clamp(-50.0, 50.0);
        w.throttle = (0.3 * err + 0.05 * w.integral).clamp(-1.0, 1.0);
        let mut frame = [0u8; 8];
        frame[..4].copy_from_slice(&(w.throttle as f32).to_le_bytes());
        frame[4..].copy_from_slice(&(tick as u32).to_le_bytes());
        if w.tx.push_or_drop(frame) {
            w.frames_sent += 1;
        }
    }
}

/// BMS: 100 ms, phase 7; drains the frames and derates the current limit with SOC and temperature.
pub struct Bms;

impl Task<SynthWorld> for Bms {
    fn name(&self) -> &str {
        "synthetic-bms"
    }
    fn period_ticks(&self) -> u32 {
        100
    }
    fn phase_ticks(&self) -> u32 {
        7
    }
    fn step(&mut self, _tick: u64, w: &mut SynthWorld) {
        let mut last = w.last_frame;
        let n = w.rx.drain_into(usize::MAX, |f| last = f);
        w.frames_received += n as u64;
        w.last_frame = last;
        let soc_factor = ((w.soc - 0.1) / 0.2).clamp(0.0, 1.0);
        let temp_factor = 1.0 - ((w.temp_c - 45.0) / 15.0).clamp(0.0, 1.0);
        w.current_limit_a = 125.0 * soc_factor * temp_factor + 5.0;
    }
}

/// The synthetic task list, in tick order.
pub fn synth_tasks() -> Vec<Box<dyn Task<SynthWorld>>> {
    vec![Box::new(Controller), Box::new(Bms), Box::new(Plant)]
}
