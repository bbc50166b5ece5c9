//! Rigid-body driveline dynamics with switchable constraints (paper section 4.2, solved as a
//! constrained system rather than per-mode equations).
//!
//! The driveline is a set of shafts with inertias `J`, external torques `tau` and linear velocity
//! constraints `a_i . w = 0`: the planetary kinematics `w1 + kp w2 - (1 + kp) w3 = 0` is one, and
//! every clutch, brake, gear and the wheel's rolling-resistance-and-brake hold is a *friction row*
//! that is either open, slipping (it transmits its capacity against the slip) or locked (it is a
//! constraint, with the holding force solved for). Each step solves the KKT system
//!
//! ```text
//! [ J  -A^T ] [ dw/dt  ]   [ tau ]
//! [ A    D  ] [ lambda ] = [  0  ]
//! ```
//!
//! (Featherstone, *Rigid Body Dynamics Algorithms*, section 8.2), where `A` holds the locked rows
//! and `D` is zero for them and one for the open ones (so their `lambda` is zero). The inverse is
//! cached per topology (which rows are locked, and their geometry), so a step is one matrix-vector
//! product. A row that locks while the shafts are moving changes the velocities by the
//! momentum-conserving projection `w+ = w- - J^-1 A^T (A J^-1 A^T)^-1 A w-` (an inelastic impact:
//! the constraint holds exactly afterwards and the kinetic energy lost is reported), and a locked
//! row whose holding force exceeds its capacity breaks into slip; so lock-up and release never
//! leave the constraints violated. The degrees of freedom are the shafts minus the independent
//! locked rows: two in hybrid mode, one with a brake locked.

use nalgebra::{SMatrix, SVector};

/// Number of shafts the solver carries.
pub const SHAFTS: usize = 5;
/// Number of constraint rows the solver carries.
pub const ROWS: usize = 7;
const KKT: usize = SHAFTS + ROWS;
const CACHE: usize = 8;
/// The key of an unused cache slot (a real key reaches it only after 2^57 geometry changes).
const EMPTY_SLOT: u64 = u64::MAX;

/// Shaft velocities or torques.
pub type ShaftVector = SVector<f64, SHAFTS>;
type KktMatrix = SMatrix<f64, KKT, KKT>;
type ShaftMatrix = SMatrix<f64, SHAFTS, SHAFTS>;

/// Slip speed below which an engaged friction row locks.
const LOCK_SLIP_RAD_S: f64 = 1e-6;

/// The kind of a constraint row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RowKind {
    /// Always enforced (gear kinematics).
    Rigid,
    /// A clutch, brake or hold: open, slipping or locked.
    Friction,
}

/// The state of a row as the rest of the plant sees it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum RowState {
    /// Not engaged: transmits nothing.
    #[default]
    Open,
    /// Engaged and slipping: transmits its capacity against the slip.
    Slipping,
    /// Engaged and locked: enforces its constraint.
    Locked,
}

#[derive(Clone, Copy, Debug)]
struct Row {
    a: ShaftVector,
    kind: RowKind,
    engaged: bool,
    capacity: f64,
    locked: bool,
}

#[derive(Clone, Copy)]
struct Topology {
    key: u64,
    kkt_inverse: KktMatrix,
    /// Per row of `kkt_inverse`, the sum of its last `ROWS` entries times zero, in column order:
    /// what those columns add to a product with a right-hand side that is zero there (a signed
    /// zero, or NaN for a non-finite entry). See [`Topology::solve_torque`].
    tail_zero: [f64; KKT],
    /// J-orthogonal projection onto the velocities that satisfy the locked rows.
    projection: ShaftMatrix,
    /// Bit `j` set when row `j` is independent of the locked rows (`|C a| > 1e-9 |a|`, with
    /// `C` the Euclidean projection onto the complement of the locked rows' span), so that it
    /// may lock: the redundancy test the step makes for every slipping row, evaluated once per
    /// topology (the key includes the geometry version, so `a` is the same at every use).
    independent_bits: u64,
}

impl Topology {
    const EMPTY: Topology = Topology {
        key: EMPTY_SLOT,
        kkt_inverse: KktMatrix::from_array_storage(nalgebra::ArrayStorage([[0.0; KKT]; KKT])),
        tail_zero: [0.0; KKT],
        projection: ShaftMatrix::from_array_storage(nalgebra::ArrayStorage(
            [[0.0; SHAFTS]; SHAFTS],
        )),
        independent_bits: 0,
    };

    /// The KKT solution for shaft torques `tau` (accelerations, then row forces):
    /// `kkt_inverse * [tau; 0]`, multiplying only the first `SHAFTS` columns.
    ///
    /// Bit for bit the full product nalgebra computes (`y = K[.,0] x0`, then
    /// `y = K[.,j] xj + y` column by column, no fused multiply-add; IEEE addition commutes):
    /// the skipped columns each add `K[i,j] * 0.0`, a signed zero, which leaves every value
    /// unchanged except turning `-0.0` into `+0.0` (or NaN for a non-finite entry); adding
    /// `tail_zero[i]`, the same terms summed in the same order, does exactly that. 60
    /// multiply-adds instead of 144 (the full product was the largest single cost of the
    /// driveline step).
    ///
    /// Column by column over the inverse's column-major storage (each column 12 contiguous
    /// entries), so the compiler multiplies and adds two rows at a time; each `x[i]` is still
    /// `K[i,0] t0`, then `+ K[i,j] tj` for `j` = 1..4 in order, then `+ tail_zero[i]`: the same
    /// operations on the same values. Indexed `k[(i, j)]`, the loops were compiled row by row
    /// into scalar code.
    fn solve_torque(&self, tau: &ShaftVector) -> SVector<f64, KKT> {
        let k = self.kkt_inverse.as_slice();
        let mut x = [0.0; KKT];
        for (xi, &kij) in x.iter_mut().zip(&k[..KKT]) {
            *xi = kij * tau[0];
        }
        for (j, column) in k.chunks_exact(KKT).enumerate().take(SHAFTS).skip(1) {
            let tj = tau[j];
            for (xi, &kij) in x.iter_mut().zip(column) {
                *xi += kij * tj;
            }
        }
        for (xi, &z) in x.iter_mut().zip(&self.tail_zero) {
            *xi += z;
        }
        SVector::from(x)
    }
}

/// Work done in one step, for the energy bookkeeping (joules, positive into the shafts).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepWork {
    /// Friction-row force times mid-step slip, per row (never positive over a slip phase).
    pub friction_j: [f64; ROWS],
    /// Kinetic energy removed by lock-up projections (non-negative).
    pub lockup_loss_j: f64,
    /// Mid-step shaft speeds (before the lock-up projection): the speeds to multiply a torque
    /// by for its work, so that the energy balance closes exactly.
    pub mid_rad_s: [f64; SHAFTS],
}

/// The driveline solver.
#[derive(Clone)]
pub struct Driveline {
    inertia: [f64; SHAFTS],
    rows: [Row; ROWS],
    speeds: ShaftVector,
    /// `0.5 sum J w^2` of `speeds`, kept whenever they change (the plant asks for it twice a
    /// step, the step computes it anyway).
    kinetic_j: f64,
    geometry_version: u64,
    /// Bit `j` set when row `j` is locked: the rows' `locked` flags as a mask, kept with them
    /// (the topology key; folding it from the rows cost more than the rest of the lookup).
    locked_bits: u64,
    /// Generalised force each row applied last step (holding force when locked), by row: one
    /// array the step writes side by side rather than a field of each row.
    force: [f64; ROWS],
    /// Bit `j` set when row `j` is a friction row (the kinds do not change).
    friction_bits: u64,
    /// Every row's geometry is finite (so a zero force times it is a signed zero, not NaN).
    geometry_finite: bool,
    /// `0.5 J` per shaft, for the kinetic energy (`0.5 J w w` is `((0.5 J) w) w`).
    half_inertia: [f64; SHAFTS],
    /// The rows' geometry by shaft: `geometry_by_shaft[i][j]` is `a_j[i]` (rows 7 zero), kept
    /// with the rows, so that all rows' dot products with one vector run side by side.
    geometry_by_shaft: [[f64; 8]; SHAFTS],
    /// Topologies by key; an unused slot has key [`EMPTY_SLOT`].
    cache: [Topology; CACHE],
    cache_next: usize,
    /// The slot the last lookup found: a step looks its topology up three times, and the
    /// locks rarely change between ticks.
    cache_last: usize,
}

impl Driveline {
    /// Shafts with `inertia` (kg m^2, each positive) and rows defined by their geometry and kind;
    /// all friction rows start open, all speeds zero.
    pub fn new(inertia: [f64; SHAFTS], rows: [(ShaftVector, RowKind); ROWS]) -> Self {
        let rows = rows.map(|(a, kind)| Row {
            a,
            kind,
            engaged: kind == RowKind::Rigid,
            capacity: 0.0,
            locked: kind == RowKind::Rigid,
        });
        let mut d = Driveline {
            inertia,
            rows,
            speeds: ShaftVector::zeros(),
            kinetic_j: 0.0,
            geometry_version: 0,
            locked_bits: 0,
            force: [0.0; ROWS],
            friction_bits: 0,
            geometry_finite: false,
            half_inertia: inertia.map(|j| 0.5 * j),
            geometry_by_shaft: [[0.0; 8]; SHAFTS],
            cache: [Topology::EMPTY; CACHE],
            cache_next: 0,
            cache_last: 0,
        };
        d.kinetic_j = d.energy_of(&d.speeds);
        d.locked_bits = d.folded_locked_mask();
        for (j, row) in d.rows.iter().enumerate() {
            d.friction_bits |= u64::from(row.kind == RowKind::Friction) << j;
        }
        d.geometry_changed();
        d
    }

    /// Derived geometry data, after a row's geometry changed.
    fn geometry_changed(&mut self) {
        self.geometry_finite = self.rows.iter().all(|r| r.a.iter().all(|x| x.is_finite()));
        for (i, by_row) in self.geometry_by_shaft.iter_mut().enumerate() {
            for (j, row) in self.rows.iter().enumerate() {
                by_row[j] = row.a[i];
            }
        }
    }

    /// Every row's dot product `a_j . w`, bit for bit `a_j.dot(&w)`: nalgebra's dot of a
    /// 5-vector is `+0.0 + a0 w0 + a1 w1 + ... + a4 w4` summed left to right, and so is each
    /// lane here (the rows side by side, which the compiler vectorises).
    fn row_dots(&self, w: &ShaftVector) -> [f64; 8] {
        let mut d = [0.0; 8];
        for (i, by_row) in self.geometry_by_shaft.iter().enumerate() {
            let wi = w[i];
            for (dj, &a) in d.iter_mut().zip(by_row) {
                *dj += a * wi;
            }
        }
        d
    }

    /// Shaft speeds, rad/s.
    pub fn speeds(&self) -> &ShaftVector {
        &self.speeds
    }

    /// Sets the speeds, then projects them onto the locked constraints.
    pub fn set_speeds(&mut self, speeds: ShaftVector) {
        let topo = self.topology();
        self.speeds = topo.projection * speeds;
        self.kinetic_j = self.energy_of(&self.speeds);
    }

    /// Kinetic energy of all shafts, 0.5 sum J w^2.
    pub fn kinetic_energy_j(&self) -> f64 {
        self.kinetic_j
    }

    /// Changes a row's geometry (a gear row on a ratio change). A locked row is opened.
    pub fn set_row_geometry(&mut self, row: usize, a: ShaftVector) {
        if self.rows[row].a != a {
            self.rows[row].a = a;
            let rigid = self.rows[row].kind == RowKind::Rigid;
            self.set_locked(row, rigid);
            self.geometry_version += 1;
            self.geometry_changed();
        }
    }

    /// Row geometry.
    pub fn row_geometry(&self, row: usize) -> &ShaftVector {
        &self.rows[row].a
    }

    /// Engages or opens a friction row, with its capacity (generalised force, Nm for a row whose
    /// geometry has unit entries). Opening releases a lock.
    pub fn set_friction(&mut self, row: usize, engaged: bool, capacity: f64) {
        let r = &mut self.rows[row];
        if r.kind == RowKind::Rigid {
            return;
        }
        r.engaged = engaged && capacity > 0.0;
        r.capacity = capacity.max(0.0);
        if !r.engaged {
            self.force[row] = 0.0;
            self.set_locked(row, false);
        }
    }

    /// The row's state.
    pub fn row_state(&self, row: usize) -> RowState {
        let r = &self.rows[row];
        if r.locked {
            RowState::Locked
        } else if r.engaged {
            RowState::Slipping
        } else {
            RowState::Open
        }
    }

    /// The generalised force the row applied in the last step (holding force when locked).
    pub fn row_force(&self, row: usize) -> f64 {
        self.force[row]
    }

    /// The row's slip speed a . w.
    pub fn row_slip(&self, row: usize) -> f64 {
        self.rows[row].a.dot(&self.speeds)
    }

    /// Degrees of freedom left by the locked rows.
    pub fn degrees_of_freedom(&mut self) -> usize {
        let topo = self.topology();
        topo.projection.rank(1e-9)
    }

    /// Locks or unlocks row `j`, keeping [`Driveline::locked_bits`] with the flag.
    fn set_locked(&mut self, j: usize, locked: bool) {
        self.rows[j].locked = locked;
        self.locked_bits = (self.locked_bits & !(1 << j)) | (u64::from(locked) << j);
    }

    /// The mask of the locked rows, folded from their flags.
    fn folded_locked_mask(&self) -> u64 {
        self.rows
            .iter()
            .enumerate()
            .fold(0u64, |m, (i, r)| m | (u64::from(r.locked) << i))
    }

    fn locked_mask(&self) -> u64 {
        debug_assert_eq!(self.locked_bits, self.folded_locked_mask());
        self.locked_bits
    }

    /// The cached topology of the current locks (built on first use). Borrowed, not copied:
    /// a copy of the 12 x 12 KKT inverse cost a tenth of the CAN loop's tick.
    fn topology(&mut self) -> &Topology {
        let slot = self.topology_slot();
        &self.cache[slot]
    }

    /// The cache slot of the current locks' topology (built on first use).
    #[inline(always)]
    fn topology_slot(&mut self) -> usize {
        let key = self.locked_mask() | (self.geometry_version << ROWS);
        let slot = if self.cache[self.cache_last].key == key {
            self.cache_last
        } else {
            match self.cache.iter().position(|t| t.key == key) {
                Some(i) => i,
                None => {
                    let i = self.cache_next;
                    self.cache[i] = self.build_topology(key);
                    self.cache_next = (i + 1) % CACHE;
                    i
                }
            }
        };
        self.cache_last = slot;
        slot
    }

    fn build_topology(&self, key: u64) -> Topology {
        let mut k = KktMatrix::zeros();
        for i in 0..SHAFTS {
            k[(i, i)] = self.inertia[i];
        }
        // Locked rows, with redundant ones (implied by the others) treated as open so that the
        // system stays regular; their holding force is then zero.
        // A fixed array, not a Vec: a topology is built in the tick whenever a lock
        // combination not in the cache appears (e.g. the HCU's limp home), so it must not
        // allocate.
        let mut basis = [ShaftVector::zeros(); ROWS];
        let mut n_basis = 0;
        let mut active = [false; ROWS];
        for (j, row) in self.rows.iter().enumerate() {
            if !row.locked {
                continue;
            }
            let mut v = row.a;
            for b in &basis[..n_basis] {
                v -= b * b.dot(&v);
            }
            let norm = v.norm();
            if norm > 1e-9 * row.a.norm().max(1e-300) {
                basis[n_basis] = v / norm;
                n_basis += 1;
                active[j] = true;
            }
        }
        let basis = &basis[..n_basis];
        let mut complement = ShaftMatrix::identity();
        for b in basis {
            complement -= b * b.transpose();
        }
        for (j, row) in self.rows.iter().enumerate() {
            let c = SHAFTS + j;
            if active[j] {
                for i in 0..SHAFTS {
                    k[(i, c)] = -row.a[i];
                    k[(c, i)] = row.a[i];
                }
            } else {
                k[(c, c)] = 1.0;
            }
        }
        let kkt_inverse = k
            .try_inverse()
            .expect("KKT matrix with positive inertias and independent rows is regular");
        // J-orthogonal projection: P = I - J^-1 A^T (A J^-1 A^T)^-1 A, built from the KKT inverse:
        // applying the impulse form of the same system to a velocity gives the projected velocity.
        let mut projection = ShaftMatrix::zeros();
        for col in 0..SHAFTS {
            // Solve [J -A^T; A D][w+; p] = [J e_col; 0].
            let mut rhs = SVector::<f64, KKT>::zeros();
            rhs[col] = self.inertia[col];
            let x = kkt_inverse * rhs;
            for i in 0..SHAFTS {
                projection[(i, col)] = x[i];
            }
        }
        let mut tail_zero = [0.0; KKT];
        for (i, z) in tail_zero.iter_mut().enumerate() {
            *z = kkt_inverse[(i, SHAFTS)] * 0.0;
            for j in SHAFTS + 1..KKT {
                *z += kkt_inverse[(i, j)] * 0.0;
            }
        }
        let mut independent = [false; ROWS];
        for (ind, row) in independent.iter_mut().zip(&self.rows) {
            *ind = (complement * row.a).norm() > 1e-9 * row.a.norm();
        }
        Topology {
            key,
            kkt_inverse,
            tail_zero,
            projection,
            independent_bits: independent
                .iter()
                .enumerate()
                .fold(0, |m, (j, &ind)| m | (u64::from(ind) << j)),
        }
    }

    /// One step of `dt_s` with external shaft torques `torque_nm`; returns the work done.
    pub fn step(&mut self, torque_nm: &ShaftVector, dt_s: f64) -> StepWork {
        let mut work = StepWork::default();
        let mut friction = [0.0; ROWS];
        // Each slipping row's slip at the start of the step, kept for the lock test below (the
        // same dot product of the same vectors: the speeds change only at the end of the step).
        let mut slip_before = [0.0; ROWS];
        // Slipping rows push against their slip with their capacity. The rows that are engaged
        // and not locked, from the masks, in row order as before.
        // (The engaged mask is folded here: kept with the flags in `set_friction`, six calls a
        // plant step, it cost more than this.)
        let engaged = self
            .rows
            .iter()
            .enumerate()
            .fold(0u64, |m, (j, r)| m | (u64::from(r.engaged) << j));
        let slipping = engaged & !self.locked_bits;
        // Bit `j` set when `friction[j]` is written: exactly the rows whose force is not zero
        // (an engaged row's capacity is positive, `signum` is +-1 or NaN), for `shaft_torques`.
        let mut forced = 0u64;
        let mut m = slipping;
        while m != 0 {
            let j = m.trailing_zeros() as usize;
            m &= m - 1;
            let row = &self.rows[j];
            let slip = row.a.dot(&self.speeds);
            slip_before[j] = slip;
            if slip.abs() > LOCK_SLIP_RAD_S {
                friction[j] = -row.capacity * slip.signum();
                forced |= 1 << j;
            }
        }
        // Solve; break locks whose holding force exceeds their capacity, one at a time.
        let mut accel;
        let mut lambda;
        // The topology of the current locks: looked up again only when they change.
        let mut slot;
        loop {
            let tau = self.shaft_torques(torque_nm, &friction, forced);
            slot = self.topology_slot();
            let x = self.cache[slot].solve_torque(&tau);
            accel = x.fixed_rows::<SHAFTS>(0).into_owned();
            lambda = x.fixed_rows::<ROWS>(SHAFTS).into_owned();
            let mut worst: Option<(usize, f64)> = None;
            // The locked friction rows, from the masks, in row order as before.
            let mut m = self.locked_bits & self.friction_bits;
            while m != 0 {
                let j = m.trailing_zeros() as usize;
                m &= m - 1;
                let row = &self.rows[j];
                // |lambda| <= capacity gives a quotient of at most 1 (division rounds
                // monotonically), never above 1 + 1e-12: skip the division, same outcome.
                let capacity = row.capacity.max(1e-12);
                if lambda[j].abs() > capacity {
                    let excess = lambda[j].abs() / capacity;
                    if excess > 1.0 + 1e-12 && worst.is_none_or(|(_, e)| excess > e) {
                        worst = Some((j, excess));
                    }
                }
            }
            match worst {
                Some((j, _)) => {
                    self.set_locked(j, false);
                    friction[j] = self.rows[j].capacity * lambda[j].signum();
                    forced |= 1 << j;
                }
                None => break,
            }
        }
        let old = self.speeds;
        let mut new = old + accel * dt_s;
        let mid = (old + new) * 0.5;
        for i in 0..SHAFTS {
            work.mid_rad_s[i] = mid[i];
        }
        let mid_slip = self.row_dots(&mid);
        for j in 0..ROWS {
            work.friction_j[j] = friction[j] * mid_slip[j] * dt_s;
            self.force[j] = if self.locked_bits & (1 << j) != 0 {
                lambda[j]
            } else {
                friction[j]
            };
        }
        // Lock rows whose slip reached zero or changed sign during the step.
        let mut locked_any = false;
        let mut newly_locked = 0u64;
        let independent = self.cache[slot].independent_bits;
        // The rows engaged and not locked now that were not released in this step are those
        // that were engaged and not locked at the start (`slipping`: a step only releases
        // locks before this point), in row order; their slip then is in `slip_before`.
        let mut m = slipping;
        while m != 0 {
            let j = m.trailing_zeros() as usize;
            m &= m - 1;
            let row = &mut self.rows[j];
            let before = slip_before[j];
            let after = row.a.dot(&new);
            let crossed = before * after <= 0.0 || after.abs() <= LOCK_SLIP_RAD_S;
            if crossed && independent & (1 << j) != 0 {
                row.locked = true;
                locked_any = true;
                newly_locked |= 1 << j;
            }
        }
        self.locked_bits |= newly_locked;
        let ke_before = self.energy_of(&new);
        if locked_any {
            slot = self.topology_slot();
        }
        new = self.cache[slot].projection * new;
        let ke_after = self.energy_of(&new);
        if locked_any {
            work.lockup_loss_j = (ke_before - ke_after).max(0.0);
        } else {
            // Pure round-off clean-up; any difference is still booked so energy closes.
            work.lockup_loss_j = ke_before - ke_after;
        }
        self.speeds = new;
        self.kinetic_j = ke_after;
        work
    }

    /// The shaft torques with the friction rows' forces: `tau = torque + sum_j a_j f_j`, added
    /// row by row in row order, bit for bit.
    ///
    /// Rows without a force (most of them) are skipped: each would add `a_ij * 0.0`, a signed
    /// zero, which leaves a nonzero partial sum unchanged and a zero one zero; only the sign of
    /// a zero result can depend on them (it is `-0.0` only when every term is), so a component
    /// that comes out zero is summed again over every row. The first term is the torque itself:
    /// unless it is `-0.0` the full sum is `+0.0` (in round-to-nearest a sum is `-0.0` only when
    /// every term is), and needs no adding up; with finite geometry, so that no skipped term is
    /// NaN.
    ///
    /// `forced` has bit `j` set for exactly the rows with `friction[j] != 0.0` (NaN included),
    /// so visiting its bits in order adds the same rows in the same order as testing each force.
    fn shaft_torques(
        &self,
        torque_nm: &ShaftVector,
        friction: &[f64; ROWS],
        forced: u64,
    ) -> ShaftVector {
        debug_assert_eq!(
            forced,
            friction
                .iter()
                .enumerate()
                .fold(0, |m, (j, &f)| m | (u64::from(f != 0.0) << j))
        );
        let mut tau = *torque_nm;
        let mut m = forced;
        while m != 0 {
            let j = m.trailing_zeros() as usize;
            m &= m - 1;
            tau += self.rows[j].a * friction[j];
        }
        for i in 0..SHAFTS {
            // With finite geometry, a zero component whose torque is not `-0.0` is already the
            // full sum's `+0.0` (every partial sum from the torque on is not `-0.0`): only a
            // `-0.0` torque, tested first as bits, can need the full sum.
            let maybe_negative_zero =
                !self.geometry_finite || torque_nm[i].to_bits() == (-0.0f64).to_bits();
            if maybe_negative_zero && tau[i] == 0.0 {
                let mut t = torque_nm[i];
                for (row, &f) in self.rows.iter().zip(friction) {
                    t += row.a[i] * f;
                }
                tau[i] = t;
            }
        }
        tau
    }

    /// `0.5 sum J w^2`, each term `0.5 J w w` evaluated left to right as before, with `0.5 J`
    /// taken from [`Driveline::half_inertia`] (the same product, formed once).
    fn energy_of(&self, w: &ShaftVector) -> f64 {
        (0..SHAFTS)
            .map(|i| self.half_inertia[i] * w[i] * w[i])
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_rng::Xorshift64;

    fn unit(i: usize) -> ShaftVector {
        let mut v = ShaftVector::zeros();
        v[i] = 1.0;
        v
    }

    fn two_shafts_and_a_clutch() -> Driveline {
        let mut clutch = ShaftVector::zeros();
        clutch[0] = 1.0;
        clutch[1] = -1.0;
        let none = (ShaftVector::zeros(), RowKind::Friction);
        Driveline::new(
            [1.0, 2.0, 1.0, 1.0, 1.0],
            [
                (clutch, RowKind::Friction),
                none,
                none,
                none,
                none,
                none,
                none,
            ],
        )
    }

    #[test]
    fn solve_torque_is_bit_for_bit_the_full_kkt_product() {
        let mut d = two_shafts_and_a_clutch();
        let mut rng = Xorshift64::new(0x9E37_79B9_7F4A_7C15);
        let mut next = || rng.next_u64();
        for lock in [false, true] {
            d.set_locked(0, lock);
            let topo = *d.topology();
            for k in 0..5000 {
                let mut tau = ShaftVector::zeros();
                for i in 0..SHAFTS {
                    let r = next();
                    // Signed zeros and exact cancellations as well as ordinary values.
                    tau[i] = match r % 5 {
                        0 => 0.0,
                        1 => -0.0,
                        2 => {
                            if k % 2 == 0 {
                                1.0
                            } else {
                                -1.0
                            }
                        }
                        _ => (r >> 11) as f64 / (1u64 << 40) as f64 - 4096.0,
                    };
                }
                let mut rhs = SVector::<f64, KKT>::zeros();
                rhs.fixed_rows_mut::<SHAFTS>(0).copy_from(&tau);
                let full = topo.kkt_inverse * rhs;
                let fast = topo.solve_torque(&tau);
                for i in 0..KKT {
                    assert_eq!(full[i].to_bits(), fast[i].to_bits(), "row {i}, tau {tau:?}");
                }
            }
        }
    }

    #[test]
    fn shaft_torques_are_bit_for_bit_the_sum_over_every_row() {
        // The hybrid's row geometry (with its zero entries), signed zeros in the torques, most
        // rows without a force, and forces that cancel a torque exactly.
        let kp = 2.98;
        let e = unit;
        let mut d = Driveline::new(
            [0.25, 0.01, 0.4, 0.05, 620.0],
            [
                (
                    ShaftVector::from([0.0, 1.0, kp, -(1.0 + kp), 0.0]),
                    RowKind::Rigid,
                ),
                (e(0) - e(1), RowKind::Friction),
                (e(1), RowKind::Friction),
                (e(2), RowKind::Friction),
                (e(3) - e(4) * 1.7177, RowKind::Friction),
                (e(4), RowKind::Friction),
                (e(0), RowKind::Friction),
            ],
        );
        d.set_speeds(ShaftVector::zeros());
        let mut rng = Xorshift64::new(0x2545_F491_4F6C_DD1D);
        let mut next = || rng.next_u64();
        for _ in 0..20_000 {
            let mut pick = |zero_share: u64| {
                let r = next();
                match r % zero_share {
                    0 => -0.0,
                    1 => 3.0,
                    2 => -3.0,
                    3 | 4 => (r >> 11) as f64 / (1u64 << 40) as f64 - 4096.0,
                    _ => 0.0,
                }
            };
            let tau = ShaftVector::from([pick(6), pick(6), pick(6), pick(6), pick(6)]);
            let friction: [f64; ROWS] = std::array::from_fn(|_| pick(9));
            let mut full = tau;
            for (row, &f) in d.rows.iter().zip(&friction) {
                full += row.a * f;
            }
            let forced = friction
                .iter()
                .enumerate()
                .fold(0, |m, (j, &f)| m | (u64::from(f != 0.0) << j));
            let fast = d.shaft_torques(&tau, &friction, forced);
            for i in 0..SHAFTS {
                assert_eq!(
                    full[i].to_bits(),
                    fast[i].to_bits(),
                    "{i}: {tau:?} {friction:?}"
                );
            }
        }
    }

    /// `Driveline::step` as it was before stop 18 (6a519e8): every dot product, the shaft
    /// torques summed over every row, the full KKT product, `0.5 J w w`; the reference for
    /// `step_is_bit_for_bit_the_reference_step`.
    fn reference_step(d: &mut Driveline, torque_nm: &ShaftVector, dt_s: f64) -> StepWork {
        let mut work = StepWork::default();
        let mut friction = [0.0; ROWS];
        for (j, row) in d.rows.iter().enumerate() {
            if row.engaged && !row.locked {
                let slip = row.a.dot(&d.speeds);
                if slip.abs() > LOCK_SLIP_RAD_S {
                    friction[j] = -row.capacity * slip.signum();
                }
            }
        }
        let mut accel;
        let mut lambda;
        let mut released = [false; ROWS];
        loop {
            let mut tau = *torque_nm;
            for (row, &f) in d.rows.iter().zip(&friction) {
                tau += row.a * f;
            }
            let topo = *d.topology();
            let mut rhs = SVector::<f64, KKT>::zeros();
            rhs.fixed_rows_mut::<SHAFTS>(0).copy_from(&tau);
            let x = topo.kkt_inverse * rhs;
            accel = x.fixed_rows::<SHAFTS>(0).into_owned();
            lambda = x.fixed_rows::<ROWS>(SHAFTS).into_owned();
            let mut worst: Option<(usize, f64)> = None;
            for (j, row) in d.rows.iter().enumerate() {
                let capacity = row.capacity.max(1e-12);
                if row.kind == RowKind::Friction && row.locked && lambda[j].abs() > capacity {
                    let excess = lambda[j].abs() / capacity;
                    if excess > 1.0 + 1e-12 && worst.is_none_or(|(_, e)| excess > e) {
                        worst = Some((j, excess));
                    }
                }
            }
            match worst {
                Some((j, _)) => {
                    d.set_locked(j, false);
                    released[j] = true;
                    friction[j] = d.rows[j].capacity * lambda[j].signum();
                }
                None => break,
            }
        }
        let old = d.speeds;
        let mut new = old + accel * dt_s;
        let mid = (old + new) * 0.5;
        for i in 0..SHAFTS {
            work.mid_rad_s[i] = mid[i];
        }
        for (j, row) in d.rows.iter_mut().enumerate() {
            work.friction_j[j] = friction[j] * row.a.dot(&mid) * dt_s;
            d.force[j] = if row.locked { lambda[j] } else { friction[j] };
        }
        let mut locked_any = false;
        let independent = d.topology().independent_bits;
        for (j, &was_released) in released.iter().enumerate() {
            let row = d.rows[j];
            if row.engaged && !row.locked && !was_released {
                let before = row.a.dot(&old);
                let after = row.a.dot(&new);
                let crossed = before * after <= 0.0 || after.abs() <= LOCK_SLIP_RAD_S;
                if crossed && independent & (1 << j) != 0 {
                    d.set_locked(j, true);
                    locked_any = true;
                }
            }
        }
        let inertia = d.inertia;
        let energy =
            |w: &ShaftVector| -> f64 { (0..SHAFTS).map(|i| 0.5 * inertia[i] * w[i] * w[i]).sum() };
        let ke_before = energy(&new);
        let projection = d.topology().projection;
        new = projection * new;
        let ke_after = energy(&new);
        if locked_any {
            work.lockup_loss_j = (ke_before - ke_after).max(0.0);
        } else {
            work.lockup_loss_j = ke_before - ke_after;
        }
        d.speeds = new;
        d.kinetic_j = ke_after;
        work
    }

    /// The hybrid's driveline (its row geometry, with zero entries).
    fn hybrid_like() -> Driveline {
        let kp = 2.98;
        let e = unit;
        Driveline::new(
            [0.25, 0.01, 0.4, 0.05, 620.0],
            [
                (
                    ShaftVector::from([0.0, 1.0, kp, -(1.0 + kp), 0.0]),
                    RowKind::Rigid,
                ),
                (e(0) - e(1), RowKind::Friction),
                (e(1), RowKind::Friction),
                (e(2), RowKind::Friction),
                (e(3) - e(4) * 1.7177, RowKind::Friction),
                (e(4), RowKind::Friction),
                (e(0), RowKind::Friction),
            ],
        )
    }

    fn assert_same_state(a: &Driveline, b: &Driveline, wa: &StepWork, wb: &StepWork, k: usize) {
        let bits = |x: f64| x.to_bits();
        for i in 0..SHAFTS {
            assert_eq!(bits(a.speeds[i]), bits(b.speeds[i]), "step {k} speed {i}");
            assert_eq!(
                bits(wa.mid_rad_s[i]),
                bits(wb.mid_rad_s[i]),
                "step {k} mid {i}"
            );
        }
        for j in 0..ROWS {
            assert_eq!(
                bits(wa.friction_j[j]),
                bits(wb.friction_j[j]),
                "step {k} row {j}"
            );
            assert_eq!(bits(a.force[j]), bits(b.force[j]), "step {k} row {j}");
            assert_eq!(a.row_state(j), b.row_state(j), "step {k} row {j}");
        }
        assert_eq!(bits(wa.lockup_loss_j), bits(wb.lockup_loss_j), "step {k}");
        assert_eq!(bits(a.kinetic_j), bits(b.kinetic_j), "step {k}");
        assert_eq!(a.locked_bits, a.folded_locked_mask(), "step {k}");
        assert_eq!(b.locked_bits, b.folded_locked_mask(), "step {k}");
    }

    #[test]
    fn step_is_bit_for_bit_the_reference_step() {
        // Random engagements, capacities, torques (signed zeros, exact cancellations), gear
        // changes, speed resets and zero-length steps on the hybrid's driveline: the step and
        // the reference agree in every bit of the speeds, forces, work and row states.
        let mut rng = Xorshift64::new(0xD1B5_4A32_D192_ED03);
        let mut fast = hybrid_like();
        let mut reference = fast.clone();
        let ratios = [1.26 * 4.88, 0.352 * 4.88, 0.26 * 4.88];
        for k in 0..200_000 {
            let r = rng.next_u64();
            if r.is_multiple_of(50) {
                // A new set of engagements.
                for row in 1..ROWS {
                    let r = rng.next_u64();
                    let capacity = match r % 4 {
                        0 => 0.0,
                        1 => 1e7,
                        _ => (r >> 20) as f64 / (1u64 << 44) as f64 * 400.0,
                    };
                    let engaged = !r.is_multiple_of(3);
                    fast.set_friction(row, engaged, capacity);
                    reference.set_friction(row, engaged, capacity);
                }
            }
            if r % 997 == 1 {
                let a = unit(3) - unit(4) * ratios[(r >> 32) as usize % 3];
                let a = if r.is_multiple_of(5) {
                    ShaftVector::zeros()
                } else {
                    a
                };
                fast.set_row_geometry(4, a);
                reference.set_row_geometry(4, a);
            }
            if r % 1999 == 2 {
                let w = ShaftVector::from_fn(|_, _| {
                    ((rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 400.0
                });
                fast.set_speeds(w);
                reference.set_speeds(w);
            }
            let tau = ShaftVector::from_fn(|_, _| {
                let r = rng.next_u64();
                match r % 7 {
                    0 => 0.0,
                    1 => -0.0,
                    2 => 5.0,
                    3 => -5.0,
                    _ => ((r >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 600.0,
                }
            });
            let dt = if r % 211 == 3 { 0.0 } else { 1e-3 };
            let wa = fast.step(&tau, dt);
            let wb = reference_step(&mut reference, &tau, dt);
            assert_same_state(&fast, &reference, &wa, &wb, k);
        }
    }

    #[test]
    fn row_dots_are_bit_for_bit_nalgebras_dot() {
        let mut d = hybrid_like();
        let mut rng = Xorshift64::new(0x94D0_49BB_1331_11EB);
        for k in 0..50_000 {
            if k % 1000 == 0 {
                let a = ShaftVector::from_fn(|_, _| match rng.next_u64() % 4 {
                    0 => 0.0,
                    1 => -0.0,
                    _ => (rng.next_u64() >> 11) as f64 / (1u64 << 50) as f64 - 4.0,
                });
                d.set_row_geometry(k / 1000 % ROWS, a);
            }
            let w = ShaftVector::from_fn(|_, _| {
                let r = rng.next_u64();
                match r % 6 {
                    0 => 0.0,
                    1 => -0.0,
                    2 => 1.0,
                    _ => (r >> 11) as f64 / (1u64 << 40) as f64 - 4096.0,
                }
            });
            let dots = d.row_dots(&w);
            for (j, row) in d.rows.iter().enumerate() {
                assert_eq!(dots[j].to_bits(), row.a.dot(&w).to_bits(), "{j}: {w:?}");
            }
        }
    }

    #[test]
    fn slipping_clutch_locks_and_conserves_momentum() {
        let mut d = two_shafts_and_a_clutch();
        d.set_speeds(ShaftVector::from([10.0, 0.0, 0.0, 0.0, 0.0]));
        d.set_friction(0, true, 5.0);
        let mut lost = 0.0;
        for _ in 0..10_000 {
            let w = d.step(&ShaftVector::zeros(), 1e-3);
            lost += w.friction_j[0] - w.lockup_loss_j;
        }
        assert_eq!(d.row_state(0), RowState::Locked);
        let w = d.speeds();
        // Momentum 1 * 10 shared by inertia 3.
        assert!((w[0] - 10.0 / 3.0).abs() < 1e-9, "{}", w[0]);
        assert!((w[0] - w[1]).abs() < 1e-12);
        // Energy lost = 50 - 0.5 * 3 * (10/3)^2.
        let expected = 50.0 - 1.5 * (10.0f64 / 3.0).powi(2);
        assert!((-lost - expected).abs() < 1e-6, "{lost} vs {expected}");
    }

    #[test]
    fn locked_clutch_breaks_when_torque_exceeds_capacity() {
        let mut d = two_shafts_and_a_clutch();
        d.set_friction(0, true, 5.0);
        d.step(&ShaftVector::zeros(), 1e-3);
        assert_eq!(d.row_state(0), RowState::Locked);
        // Torque on shaft 0 only: holding force = 2/3 of it.
        d.step(&ShaftVector::from([6.0, 0.0, 0.0, 0.0, 0.0]), 1e-3);
        assert_eq!(d.row_state(0), RowState::Locked);
        assert!((d.row_force(0) + 4.0).abs() < 1e-9, "{}", d.row_force(0));
        d.step(&ShaftVector::from([9.0, 0.0, 0.0, 0.0, 0.0]), 1e-3);
        assert_eq!(d.row_state(0), RowState::Slipping);
        assert!(d.row_slip(0) > 0.0);
    }

    #[test]
    fn redundant_locks_stay_regular() {
        // Shaft 0 held to ground twice over (row 1 and row 2 both e0) plus a clutch.
        let mut clutch = ShaftVector::zeros();
        clutch[0] = 1.0;
        clutch[1] = -1.0;
        let none = (ShaftVector::zeros(), RowKind::Friction);
        let mut d = Driveline::new(
            [1.0; SHAFTS],
            [
                (clutch, RowKind::Friction),
                (unit(0), RowKind::Friction),
                (unit(1), RowKind::Friction),
                none,
                none,
                none,
                none,
            ],
        );
        for r in 0..3 {
            d.set_friction(r, true, 100.0);
        }
        for _ in 0..10 {
            d.step(&ShaftVector::from([1.0, 1.0, 0.0, 0.0, 0.0]), 1e-3);
        }
        assert!(d.speeds().iter().all(|w| w.is_finite() && w.abs() < 1e-12));
    }
}
