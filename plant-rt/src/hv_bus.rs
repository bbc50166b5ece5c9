//! The high-voltage bus between the pack and its loads: the main contactor, its precharge
//! circuit and the inverter's DC-link capacitor.
//!
//! The paper has no contactor (its pack is always connected). A pack behind a BMS is not: at
//! key-on the contactor is open and the DC link is discharged, the BMS precharges the link
//! through a resistor and then closes the contactor. The bench's plant follows the contactor
//! position it is given (in the CAN loop, the `ContactorState` the BMS reports):
//!
//! - **Closed** (or welded): the link is the pack's terminals, `V_link = u`.
//! - **Contact faults** ([`ContactFault`], [`contacts`]): contacts that stay open whatever they
//!   are told (a contactor that drops out under load, or never closes), or welded contacts that
//!   stay closed once closed. The plant is given the contacts' position, not the command.
//! - **Precharge**: the pack charges the link capacitor `C` through the precharge resistor
//!   `R_pre`; with the pack's EMF `e` and resistance `r` (section 4.3) this is the RC circuit
//!   `C dV/dt = (e - V) / (R_pre + r)`, solved exactly over a step:
//!   `V(t + dt) = e - (e - V(t)) exp(-dt / ((R_pre + r) C))` ([`precharged_v`]); the pack
//!   delivers the step's mean current `C (V(t + dt) - V(t)) / dt`.
//! - **Open**: no pack current; the link discharges through its bleeder resistor,
//!   `V(t + dt) = V(t) exp(-dt / (R_bleed C))` ([`bled_v`]).
//! - **Closing onto a link not at the pack's voltage** (a BMS that skipped or cut short the
//!   precharge, or closed again after the link bled down): the pack charges the link through its
//!   own resistance `r`, the inrush, `V(t + dt) = u_0 - (u_0 - V) exp(-dt / (r C))` with
//!   `u_0 = e - r i_load` ([`charged_v`]), its mean current `C dV / dt` on top of the loads', step
//!   after step until the link is within [`LINK_SETTLED_V`] of the terminal voltage. From 0 V the
//!   first step's mean is about 220 A (`r C` = 0.46 ms), the peak `e / r` about 700 A.
//!
//! - **The inverter on the link alone** (contactor open or precharging, e.g. a BMS that opens it
//!   under load): the inverter keeps switching on what the link capacitor holds while its voltage
//!   is inside the window `(V_min, V_max)` (the motor's cutoff voltages, 200 and 450 V); its
//!   hardware protection gates it off outside. Within a step it can give at most what takes the
//!   capacitor [`PROTECTION_OVERSHOOT_V`] past the window's edge ([`link_power_window_w`]), so
//!   the motor's torque is cut to
//!   that DC power at once (an inverter's current limit acts within microseconds), and the link
//!   moves by the energy it gave, `C V'^2 / 2 = C V^2 / 2 - P_dc dt` ([`drained_v`]). Motoring at
//!   30 kW from 320 V empties the link to 200 V within 2 ms; regenerating takes it to 450 V,
//!   where the inverter's over-voltage protection gates it off. Precharging, the RC
//!   step comes first, then the inverter's draw (one after the other within the step).
//!
//! - **Active discharge** (stop 26): the inverter can switch its discharge resistor
//!   `R_ad` across the link (its controller decides when:
//!   [`crate::hybrid::HybridCommand::active_discharge`]).
//!   With the contactor open it empties the link with the bleeder in parallel,
//!   `V(t + dt) = V(t) exp(-dt / (R_ad C))` on top of [`bled_v`] ([`discharged_v`]: the product of
//!   the two exponentials is the parallel resistors' exact solution): 100 ohm x 1 mF = 0.1 s,
//!   from 330 V to 60 V in 0.17 s. With the contacts closed (welded) the pack feeds the resistor,
//!   `u^2 / R_ad` (about 1.1 kW, 3.3 A at 330 V), booked with the motor and controller losses.
//!
//! The DC/DC converter of the 12 V net (and the starter that the 12 V net feeds) is on the pack
//! only with the contactor closed: its enable waits for it (an assumption; a real vehicle's
//! sequence is the same in effect). While the contactor is open or precharging the 12 V battery
//! carries the auxiliaries and the starter;
//! [`crate::energy::EnergyLedger::low_voltage_battery_j`] books what it gave.

use crate::params::{ParamError, ParamReader};

/// Main contactor position, as the plant is told it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub enum MainContactor {
    /// Open: the pack is disconnected, the link bleeds down.
    Open,
    /// The precharge contactor is closed: the pack charges the link through the resistor.
    Precharge,
    /// Closed: the pack feeds the loads. A plant without a BMS (the direct loop) runs closed.
    #[default]
    Closed,
}

/// A fault of the contactors' contacts: what they do instead of what their coils are told.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum ContactFault {
    /// The main and precharge contactors are open whatever they are told (their coils' supply
    /// lost, a broken contact): a closed contactor drops out, and a precharge does nothing.
    Open,
    /// The main contactor's contacts are welded: once closed, they stay closed whatever they are
    /// told (a contactor that broke a large current, or closed onto an undischarged link, can
    /// weld). Told to close, they close as usual.
    Welded,
}

/// The contacts' position when the coils are told `told` under `fault`: `told` without a fault,
/// open under `ContactFault::Open`, and under `ContactFault::Welded` `told` except that contacts
/// closed under the fault stay closed.
///
/// `fused` is the weld's state, kept by the caller: set when the contacts are closed under the
/// welded fault, cleared when the fault ends (the scenario's window: the bench's way of repairing
/// the contactor). No allocation.
pub fn contacts(
    told: MainContactor,
    fault: Option<ContactFault>,
    fused: &mut bool,
) -> MainContactor {
    match fault {
        None => {
            *fused = false;
            told
        }
        Some(ContactFault::Open) => {
            *fused = false;
            MainContactor::Open
        }
        Some(ContactFault::Welded) => {
            *fused |= told == MainContactor::Closed;
            if *fused {
                MainContactor::Closed
            } else {
                told
            }
        }
    }
}

/// Parameters of the high-voltage bus (the `[hv_bus]` section).
#[derive(Clone, Debug, PartialEq)]
pub struct HvBusParams {
    /// DC-link capacitance of the inverter.
    pub link_capacitance_f: f64,
    /// Precharge resistor.
    pub precharge_resistance_ohm: f64,
    /// Bleeder resistor across the link.
    pub bleed_resistance_ohm: f64,
    /// The inverter's active-discharge resistor, switched across the link by its controller.
    pub active_discharge_resistance_ohm: f64,
}

impl HvBusParams {
    /// Reads the `[hv_bus]` section.
    pub fn read(r: &mut ParamReader) -> Result<Self, ParamError> {
        Ok(HvBusParams {
            link_capacitance_f: r.f64("hv_bus", "link_capacitance_f", 1e-6..=0.1)?,
            precharge_resistance_ohm: r.f64(
                "hv_bus",
                "precharge_resistance_ohm",
                1.0..=10_000.0,
            )?,
            bleed_resistance_ohm: r.f64("hv_bus", "bleed_resistance_ohm", 100.0..=1e7)?,
            active_discharge_resistance_ohm: r.f64(
                "hv_bus",
                "active_discharge_resistance_ohm",
                1.0..=10_000.0,
            )?,
        })
    }
}

/// One step of the link capacitor charged from a source `V_s` through `R`:
/// `V(t + dt) = V_s - (V_s - V) exp(-dt / (R C))`, the exact solution of `C dV/dt = (V_s - V) / R`.
pub fn charged_v(p: &HvBusParams, link_v: f64, source_v: f64, series_ohm: f64, dt_s: f64) -> f64 {
    let tau_s = series_ohm * p.link_capacitance_f;
    source_v - (source_v - link_v) * (-dt_s / tau_s).exp()
}

/// One step of the precharge circuit: [`charged_v`] from the pack's EMF through `R_pre + r`
/// (module documentation).
pub fn precharged_v(p: &HvBusParams, link_v: f64, emf_v: f64, pack_r_ohm: f64, dt_s: f64) -> f64 {
    charged_v(
        p,
        link_v,
        emf_v,
        p.precharge_resistance_ohm + pack_r_ohm,
        dt_s,
    )
}

/// A closed link within this of the pack's terminal voltage has settled: from the next step it
/// is the terminal voltage (the charge left, at most `C x 0.1 V` = 0.1 mC, is not booked). Not
/// finer: while the loads change, the link lags the terminal voltage by a tenth of each step's
/// change (`exp(-dt / (r C))` = 0.11), the capacitor's share of a load step, which the plant of
/// a settled link does not follow (the direct loop's plant never does).
pub const LINK_SETTLED_V: f64 = 0.1;

/// One step of the bleeder: `V(t + dt) = V exp(-dt / (R_bleed C))` (module documentation).
pub fn bled_v(p: &HvBusParams, link_v: f64, dt_s: f64) -> f64 {
    link_v * (-dt_s / (p.bleed_resistance_ohm * p.link_capacitance_f)).exp()
}

/// One step of the active discharge on an open link, on top of the bleeder's [`bled_v`]:
/// `V(t + dt) = V exp(-dt / (R_ad C))` (module documentation).
pub fn discharged_v(p: &HvBusParams, link_v: f64, dt_s: f64) -> f64 {
    link_v * (-dt_s / (p.active_discharge_resistance_ohm * p.link_capacitance_f)).exp()
}

/// The power the active-discharge resistor takes from a link held at `link_v` (contacts
/// closed): `V^2 / R_ad`.
pub fn discharge_power_w(p: &HvBusParams, link_v: f64) -> f64 {
    link_v * link_v / p.active_discharge_resistance_ohm
}

/// How far past a cutoff the inverter's hardware protection lets the link go within a step
/// before its gates are off: 0.1 V. The power window is computed to the cutoff plus this, so
/// that a link driven to the cutoff reaches it (the MCU's voltage faults are `V <= V_min` and
/// `V >= V_max`) instead of approaching it step after step.
pub const PROTECTION_OVERSHOOT_V: f64 = 0.1;

/// The DC power the link capacitor alone can give the inverter, and take from it, in one step
/// before its voltage leaves the inverter's window `(v_min, v_max)`: from the capacitor's energy
/// `C V^2 / 2`, `P_give = C (V^2 - V_min^2) / (2 dt)` and `P_take = C (V_max^2 - V^2) / (2 dt)`,
/// each at least 0. Returns `(give_w, take_w)`.
pub fn link_power_window_w(
    p: &HvBusParams,
    link_v: f64,
    v_min: f64,
    v_max: f64,
    dt_s: f64,
) -> (f64, f64) {
    let c_per_2dt = p.link_capacitance_f / (2.0 * dt_s);
    let v2 = link_v * link_v;
    (
        (c_per_2dt * (v2 - v_min * v_min)).max(0.0),
        (c_per_2dt * (v_max * v_max - v2)).max(0.0),
    )
}

/// The link voltage after the inverter drew `dc_w` from the capacitor alone for `dt_s` (negative:
/// fed it), from its energy: `C V'^2 / 2 = C V^2 / 2 - P dt`, at least 0 V (the capacitor cannot
/// give more than it holds). Returns `(voltage, energy given)`, the energy `C (V^2 - V'^2) / 2`
/// in joules (negative when it was charged).
pub fn drained_v(p: &HvBusParams, link_v: f64, dc_w: f64, dt_s: f64) -> (f64, f64) {
    let half_c = 0.5 * p.link_capacitance_f;
    let before_j = half_c * link_v * link_v;
    let after_j = (before_j - dc_w * dt_s).max(0.0);
    ((after_j / half_c).sqrt(), before_j - after_j)
}

/// The mean current that moves the link capacitor from `from_v` to `to_v` in `dt_s`:
/// `C (V(t + dt) - V(t)) / dt`.
pub fn charging_current_a(p: &HvBusParams, from_v: f64, to_v: f64, dt_s: f64) -> f64 {
    p.link_capacitance_f * (to_v - from_v) / dt_s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn welded_contacts_stay_closed_once_closed_and_open_contacts_never_close() {
        use MainContactor::*;
        let mut fused = false;
        let welded = Some(ContactFault::Welded);
        // Welded while open: the contacts follow until they close, then stay closed.
        assert_eq!(contacts(Precharge, welded, &mut fused), Precharge);
        assert_eq!(contacts(Open, welded, &mut fused), Open);
        assert_eq!(contacts(Closed, welded, &mut fused), Closed);
        assert_eq!(contacts(Open, welded, &mut fused), Closed);
        assert_eq!(contacts(Precharge, welded, &mut fused), Closed);
        // The fault's end repairs them.
        assert_eq!(contacts(Open, None, &mut fused), Open);
        assert!(!fused);
        for told in [Open, Precharge, Closed] {
            assert_eq!(contacts(told, Some(ContactFault::Open), &mut fused), Open);
            assert_eq!(contacts(told, None, &mut fused), told);
        }
    }

    fn params() -> HvBusParams {
        HvBusParams {
            link_capacitance_f: 1.0e-3,
            precharge_resistance_ohm: 50.0,
            bleed_resistance_ohm: 10_000.0,
            active_discharge_resistance_ohm: 100.0,
        }
    }

    #[test]
    fn the_active_discharge_empties_an_open_link_below_60_v_in_0_17_s() {
        let p = params();
        let tau_s = 1.0
            / (1.0 / (p.bleed_resistance_ohm * p.link_capacitance_f)
                + 1.0 / (p.active_discharge_resistance_ohm * p.link_capacitance_f));
        let mut v = 330.0;
        let mut below_60_ms = None;
        for k in 1..=1000 {
            v = discharged_v(&p, bled_v(&p, v, 1e-3), 1e-3);
            let exact = 330.0 * (-(k as f64) * 1e-3 / tau_s).exp();
            assert!((v - exact).abs() < 1e-9, "{k} ms: {v} V, exact {exact} V");
            if v < 60.0 && below_60_ms.is_none() {
                below_60_ms = Some(k);
            }
        }
        // tau = 1 / (1 / 10 s + 1 / 0.1 s) = 99 ms; ln(330 / 60) tau = 169 ms.
        assert_eq!(below_60_ms, Some(169));
        assert!((discharge_power_w(&p, 330.0) - 1089.0).abs() < 1e-9);
    }

    #[test]
    fn precharge_follows_the_rc_curve_and_the_charge_is_the_capacitors() {
        let p = params();
        let (e, r, dt) = (300.0, 0.5, 1e-3);
        let tau = (p.precharge_resistance_ohm + r) * p.link_capacitance_f;
        let (mut v, mut charge_c) = (0.0, 0.0);
        for k in 1..=300 {
            let next = precharged_v(&p, v, e, r, dt);
            charge_c += charging_current_a(&p, v, next, dt) * dt;
            v = next;
            let t = k as f64 * dt;
            let exact = e * (1.0 - (-t / tau).exp());
            assert!((v - exact).abs() < 1e-9, "{t} s: {v} V, exact {exact} V");
        }
        // After 300 ms, about 5.9 time constants: within 0.3 % of the EMF.
        assert!(v > 0.997 * e && v < e, "{v} V");
        assert!((charge_c - p.link_capacitance_f * v).abs() < 1e-12);
        // The first step's current is about e / (R_pre + r).
        let i0 = charging_current_a(&p, 0.0, precharged_v(&p, 0.0, e, r, dt), dt);
        assert!(
            (i0 - e / (p.precharge_resistance_ohm + r)).abs() < 0.1,
            "{i0} A"
        );
    }

    #[test]
    fn an_open_link_bleeds_down_with_its_time_constant() {
        let p = params();
        let mut v = 300.0;
        for _ in 0..10_000 {
            v = bled_v(&p, v, 1e-3);
        }
        // 10 s is one time constant (10 kOhm x 1 mF).
        assert!((v - 300.0 / std::f64::consts::E).abs() < 1e-6, "{v} V");
    }
}
