//! The Python bindings, `flockz._core`: one thin layer over the crate, and the only file that
//! knows about Python. Arrays cross as numpy float64; parameters and scenarios as JSON text,
//! which Python's `json` writes with exactly round-tripping floats.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::RecvTimeoutError;
use std::time::Duration;

use nalgebra::Vector3;
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};

use crate::agent::AgentBrain;
use crate::decision::{decide, Decision};
use crate::engine::{simulate as run_one, simulate_many_with, Run, RunOptions};
use crate::geometry::{relative_geometry, Kinematics};
use crate::inbox::Inbox;
use crate::interaction::pair_terms;
use crate::link::{Fate, StateMsg};
use crate::metrics;
use crate::neighbors::{influence, TopK};
use crate::params::{ParamError, Params, Scales};
use crate::scenario::Scenario;
use crate::summary::{Summary, SummaryAccumulator};
use crate::world::{Telemetry, World};

fn value_error(e: ParamError) -> PyErr {
    PyValueError::new_err(e.0)
}

fn vec3(s: &[f64], what: &str) -> PyResult<Vector3<f64>> {
    if s.len() != 3 {
        return Err(PyValueError::new_err(format!(
            "{what} must have 3 components, got {}",
            s.len()
        )));
    }
    Ok(Vector3::new(s[0], s[1], s[2]))
}

fn finite(s: &[f64], what: &str) -> PyResult<()> {
    if s.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(PyValueError::new_err(format!("{what} must be finite")))
    }
}

/// `[x, y, z, vx, vy, vz, phi_r]` -> kinematics.
fn own_row(id: u32, row: &[f64]) -> PyResult<Kinematics> {
    if row.len() != 7 {
        return Err(PyValueError::new_err(format!(
            "own state must be [x,y,z,vx,vy,vz,phi_r], got {} values",
            row.len()
        )));
    }
    finite(row, "own state")?;
    Ok(Kinematics::new(
        id,
        Vector3::new(row[0], row[1], row[2]),
        Vector3::new(row[3], row[4], row[5]),
        row[6],
    ))
}

/// `[id, x, y, z, vx, vy, vz, phi_r]` -> kinematics.
fn peer_row(row: &[f64]) -> PyResult<Kinematics> {
    if row.len() != 8 {
        return Err(PyValueError::new_err(format!(
            "peer state must be [id,x,y,z,vx,vy,vz,phi_r], got {} values",
            row.len()
        )));
    }
    finite(row, "peer state")?;
    if row[0] < 0.0 || row[0] > u32::MAX as f64 || row[0].fract() != 0.0 {
        return Err(PyValueError::new_err(format!(
            "peer id {} must be a non-negative integer",
            row[0]
        )));
    }
    own_row(row[0] as u32, &row[1..])
}

fn decision_dict<'py>(py: Python<'py>, d: &Decision, top: &TopK) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    out.set_item("omega", d.omega)?;
    out.set_item("v_cmd", d.v_cmd)?;
    out.set_item("vz_cmd", d.vz_cmd)?;
    out.set_item("dphi", d.dphi)?;
    out.set_item("dv", d.dv)?;
    out.set_item("dvz", d.dvz)?;
    out.set_item(
        "neighbours",
        top.chosen().iter().map(|c| c.id).collect::<Vec<u32>>(),
    )?;
    out.set_item(
        "influences",
        top.chosen()
            .iter()
            .map(|c| c.influence())
            .collect::<Vec<f64>>(),
    )?;
    Ok(out)
}

/// Nanoseconds per pair interaction (fast pair path) with `n` agents all considering each other.
#[pyfunction]
#[pyo3(signature = (n, reps, seed=1))]
fn pair_interaction_ns(py: Python<'_>, n: usize, reps: usize, seed: u64) -> PyResult<f64> {
    if n < 2 || reps == 0 {
        return Err(PyValueError::new_err("need n >= 2 and reps >= 1"));
    }
    Ok(py.allow_threads(|| crate::bench::pair_interaction_ns(n, reps, seed)))
}

/// [`pair_interaction_ns`] of the straightforward pair path (the reference), same swarm.
#[pyfunction]
#[pyo3(signature = (n, reps, seed=1))]
fn pair_interaction_ns_reference(
    py: Python<'_>,
    n: usize,
    reps: usize,
    seed: u64,
) -> PyResult<f64> {
    if n < 2 || reps == 0 {
        return Err(PyValueError::new_err("need n >= 2 and reps >= 1"));
    }
    Ok(py.allow_threads(|| crate::bench::pair_interaction_ns_reference(n, reps, seed)))
}

/// The straightforward pair path when `reference`, else the fast one.
fn pair_path(reference: bool) -> crate::decision::PairPath {
    if reference {
        crate::decision::PairPath::Reference
    } else {
        crate::decision::PairPath::Fast
    }
}

/// The compiled copies of the lane loops this CPU runs, widest first (`pair_lanes::Simd`), and
/// the shortest loops the widest runs: of one run's decisions and, by their longest diagonal, of
/// runs side by side (shorter ones take the next, `Simd::for_length`).
#[pyfunction]
fn lane_copies() -> (Vec<String>, usize, usize) {
    let copies = crate::pair_lanes::Simd::available();
    let names = copies.iter().map(|s| format!("{s:?}")).collect();
    let from = match copies.first() {
        Some(crate::pair_lanes::Simd::Avx512) => (
            crate::pair_lanes::AVX512_FROM,
            crate::run_lanes::AVX512_FROM,
        ),
        _ => (0, 0),
    };
    (names, from.0, from.1)
}

/// Nanoseconds per directed pair interaction inside the whole-swarm decision (`decide_all`, the
/// batch engine's perfect-link path), fast or, with `reference`, straightforward; same swarm.
#[pyfunction]
#[pyo3(signature = (n, reps, reference=false, seed=1))]
fn swarm_pair_ns(
    py: Python<'_>,
    n: usize,
    reps: usize,
    reference: bool,
    seed: u64,
) -> PyResult<f64> {
    if n < 2 || reps == 0 {
        return Err(PyValueError::new_err("need n >= 2 and reps >= 1"));
    }
    let path = pair_path(reference);
    Ok(py.allow_threads(|| crate::bench::swarm_pair_ns_with(path, n, reps, seed)))
}

/// Agent-steps per second of one batch run on the calling thread (`n` agents, 20 Hz, no arena),
/// through the fast pair path or, with `reference`, the straightforward one; with
/// `side_by_side`, of four runs side by side (the fast path), as a sweep runs them.
#[pyfunction]
#[pyo3(signature = (n, duration, reference=false, seed=1, side_by_side=false))]
fn agent_steps_per_s(
    py: Python<'_>,
    n: usize,
    duration: f64,
    reference: bool,
    seed: u64,
    side_by_side: bool,
) -> PyResult<f64> {
    if n < 1 || !(duration > 0.0 && duration.is_finite()) {
        return Err(PyValueError::new_err(
            "need n >= 1 and a finite duration > 0",
        ));
    }
    if reference && side_by_side {
        return Err(PyValueError::new_err(
            "runs side by side take the fast pair path only: reference=True and side_by_side=True",
        ));
    }
    let path = pair_path(reference);
    Ok(py.allow_threads(|| {
        if side_by_side {
            crate::bench::agent_steps_side_by_side_per_s(n, duration, seed)
        } else {
            crate::bench::agent_steps_per_s(path, n, duration, seed)
        }
    }))
}

/// The default parameters (preset `paper-sim`) as a JSON object.
/// A peer's state broadcast as `(id, seq, tick, t, [x, y, z, vx, vy, vz, phi_r])` when the fast
/// reader vouches for it (`wire.rs`), else None: the caller decodes it with `flockz.wire`.
#[pyfunction]
#[pyo3(signature = (key, payload, n_agents=None))]
#[allow(clippy::type_complexity)]
fn decode_state<'py>(
    py: Python<'py>,
    key: &str,
    payload: &[u8],
    n_agents: Option<u32>,
) -> Option<(u32, u64, u64, f64, Bound<'py, PyArray1<f64>>)> {
    let m = crate::wire::decode_state(key, payload, n_agents)?;
    let row = [
        m.pos.x, m.pos.y, m.pos.z, m.vel.x, m.vel.y, m.vel.z, m.phi_r,
    ];
    Some((m.id, m.seq, m.tick, m.t, PyArray1::from_slice(py, &row)))
}

#[pyfunction]
fn default_params_json() -> String {
    Params::default().to_json()
}

/// Check a scenario as the engine reads it; returns its normalised JSON.
#[pyfunction]
fn check_scenario_json(scenario_json: &str) -> PyResult<String> {
    Ok(Scenario::from_json(scenario_json)
        .map_err(value_error)?
        .to_json())
}

/// The decision function with a fixed parameter set: what an agent process calls every tick.
#[pyclass(module = "flockz._core")]
struct Model {
    params: Params,
    top: TopK,
}

#[pymethods]
impl Model {
    #[new]
    fn new(params_json: &str) -> PyResult<Self> {
        let params = Params::from_json(params_json).map_err(value_error)?;
        Ok(Model {
            top: TopK::new(params.k),
            params,
        })
    }

    fn params_json(&self) -> String {
        self.params.to_json()
    }

    /// Decide for `own` = [x,y,z,vx,vy,vz,phi_r] given peers (M, 8) = [id, x..phi_r], intruders
    /// (K, 3) and the drawn noises [n_phi, n_v, n_z].
    fn decide<'py>(
        &mut self,
        py: Python<'py>,
        own: PyReadonlyArray1<'py, f64>,
        peers: PyReadonlyArray2<'py, f64>,
        intruders: PyReadonlyArray2<'py, f64>,
        noise: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let own = own_row(u32::MAX, own.as_slice()?)?;
        let peers_view = peers.as_array();
        let mut ks = Vec::with_capacity(peers_view.nrows());
        for row in peers_view.rows() {
            ks.push(peer_row(&row.to_vec())?);
        }
        let intr_view = intruders.as_array();
        let mut intr = Vec::with_capacity(intr_view.nrows());
        for row in intr_view.rows() {
            let row = row.to_vec();
            finite(&row, "intruder")?;
            intr.push(vec3(&row, "intruder")?);
        }
        let noise = noise.as_slice()?;
        if noise.len() != 3 {
            return Err(PyValueError::new_err("noise must be [n_phi, n_v, n_z]"));
        }
        finite(noise, "noise")?;
        let d = decide(
            &own,
            &ks,
            &intr,
            [noise[0], noise[1], noise[2]],
            &self.params,
            &mut self.top,
        );
        decision_dict(py, &d, &self.top)
    }

    /// The four social terms and the influence of `peer` (8,) on `own` (7,).
    fn pair_terms<'py>(
        &self,
        py: Python<'py>,
        own: PyReadonlyArray1<'py, f64>,
        peer: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let i = own_row(u32::MAX, own.as_slice()?)?;
        let j = peer_row(peer.as_slice()?)?;
        let s = Scales::of(&self.params);
        let t = pair_terms(&relative_geometry(&i, &j, &s), &self.params, &s);
        let out = PyDict::new(py);
        out.set_item("dphi_ali", t.dphi_ali)?;
        out.set_item("dphi_att", t.dphi_att)?;
        out.set_item("dv", t.dv)?;
        out.set_item("dvz", t.dvz)?;
        out.set_item("influence", influence(&t, i.speed))?;
        Ok(out)
    }
}

fn array<'py, const D: usize>(
    py: Python<'py>,
    v: Vec<f64>,
    shape: [usize; D],
) -> PyResult<Bound<'py, PyAny>> {
    Ok(PyArray1::from_vec(py, v)
        .reshape(shape.to_vec())?
        .into_any())
}

fn array_i64<'py, const D: usize>(
    py: Python<'py>,
    v: Vec<i64>,
    shape: [usize; D],
) -> PyResult<Bound<'py, PyAny>> {
    Ok(PyArray1::from_vec(py, v)
        .reshape(shape.to_vec())?
        .into_any())
}

fn summary_dict<'py>(py: Python<'py>, s: &Summary) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("agents", s.agents)?;
    d.set_item("duration", s.duration)?;
    d.set_item("seed", s.seed)?;
    d.set_item("samples", s.samples)?;
    d.set_item("mean_p", s.mean_p)?;
    d.set_item("std_p", s.std_p)?;
    d.set_item("mean_d", s.mean_d)?;
    d.set_item("mean_dmin", s.mean_dmin)?;
    d.set_item("min_dmin", s.min_dmin)?;
    d.set_item("chi_p", s.chi_p)?;
    d.set_item("collisions", s.collisions)?;
    d.set_item("mean_milling", s.mean_milling)?;
    d.set_item("final_g_ali", s.final_g_ali)?;
    d.set_item("final_g_att", s.final_g_att)?;
    Ok(d)
}

fn run_dict<'py>(py: Python<'py>, run: Run, opts: RunOptions) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    out.set_item("summary", summary_dict(py, &run.summary)?)?;
    let r = run.recording;
    let (rows, n, k) = (r.t.len(), r.agents, r.k);
    out.set_item("t", array(py, r.t, [rows])?)?;
    if opts.states {
        out.set_item("pos", array(py, r.pos, [rows, n, 3])?)?;
        out.set_item("vel", array(py, r.vel, [rows, n, 3])?)?;
        out.set_item("phi_r", array(py, r.phi_r, [rows, n])?)?;
        out.set_item("neighbours", array_i64(py, r.neighbours, [rows, n, k])?)?;
    }
    if opts.metrics {
        out.set_item("P", array(py, r.p, [rows])?)?;
        out.set_item("D", array(py, r.d, [rows])?)?;
        out.set_item("dmin", array(py, r.dmin, [rows])?)?;
        out.set_item("milling", array(py, r.milling, [rows])?)?;
        out.set_item("intruder_pos", array(py, r.intruder_pos, [rows, 3])?)?;
        out.set_item(
            "intruder_approach",
            array_i64(py, r.intruder_approach, [rows])?,
        )?;
        out.set_item("g_ali", array(py, r.g_ali, [rows])?)?;
        out.set_item("g_att", array(py, r.g_att, [rows])?)?;
    }
    if opts.messages {
        out.set_item("telemetry", array(py, r.telemetry, [rows, n, 7])?)?;
        out.set_item(
            "intruder_tracks",
            array(py, r.intruder_tracks, [rows, r.intruders, 7])?,
        )?;
        out.set_item("commands", array(py, r.commands, [rows, n, 3])?)?;
        out.set_item("broadcast_seq", array_i64(py, r.broadcast_seq, [rows])?)?;
        out.set_item("influences", array(py, r.influences, [rows, n, k])?)?;
        out.set_item("links", array_i64(py, r.links, [rows, n, n, 3])?)?;
    }
    Ok(out)
}

/// Run one scenario (JSON) with one seed, the GIL released; `messages` keeps what a distributed
/// run's processes would publish (`RunOptions::messages`).
#[pyfunction]
#[pyo3(signature = (scenario_json, seed, states=true, metrics=true, messages=false))]
fn simulate<'py>(
    py: Python<'py>,
    scenario_json: &str,
    seed: u64,
    states: bool,
    metrics: bool,
    messages: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let sc = Scenario::from_json(scenario_json).map_err(value_error)?;
    let opts = RunOptions {
        states,
        metrics,
        full_links: false,
        messages,
    };
    let run = py
        .allow_threads(|| run_one(&sc, seed, opts))
        .map_err(value_error)?;
    run_dict(py, run, opts)
}

/// Run many (scenario, seed) jobs on `threads` threads (all cores when None), the GIL released.
/// `progress(done)` is called from the calling thread a few times a second. Ctrl-C between those
/// calls, or an exception from `progress`, stops the sweep: the runs in flight finish, no other
/// starts, and the exception is raised. Runs of one swarm size
/// and length go four at a time side by side unless `side_by_side` is false (for the benchmarks
/// that time both): the results are the same bits either way.
#[pyfunction]
#[pyo3(signature = (scenario_jsons, seeds, threads=None, states=false, metrics=false, progress=None, side_by_side=true))]
#[allow(clippy::too_many_arguments)]
fn sweep<'py>(
    py: Python<'py>,
    scenario_jsons: Vec<String>,
    seeds: Vec<u64>,
    threads: Option<usize>,
    states: bool,
    metrics: bool,
    progress: Option<Bound<'py, PyAny>>,
    side_by_side: bool,
) -> PyResult<Bound<'py, PyList>> {
    if scenario_jsons.len() != seeds.len() {
        return Err(PyValueError::new_err(format!(
            "{} scenarios but {} seeds: give one seed per scenario",
            scenario_jsons.len(),
            seeds.len()
        )));
    }
    let mut jobs = Vec::with_capacity(seeds.len());
    for (n, (text, seed)) in scenario_jsons.iter().zip(&seeds).enumerate() {
        let sc = Scenario::from_json(text)
            .map_err(|e| PyValueError::new_err(format!("job {n}: {}", e.0)))?;
        jobs.push((sc, *seed));
    }
    let opts = RunOptions {
        states,
        metrics,
        full_links: false,
        messages: false,
    };
    let progress: Option<Py<PyAny>> = progress.map(|b| b.unbind());
    let done = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let (results, failed) = py.allow_threads(|| {
        std::thread::scope(|scope| {
            // The worker says when it is done (or, panicking, drops the sender): the sweep
            // returns then, not at the next tick of the progress loop.
            let (finished, wait) = std::sync::mpsc::sync_channel::<()>(1);
            let (jobs, done, stop) = (&jobs, &done, &stop);
            let worker = scope.spawn(move || {
                let out = simulate_many_with(
                    jobs,
                    threads,
                    opts,
                    side_by_side,
                    &|n| {
                        done.fetch_add(n, Ordering::Relaxed);
                    },
                    stop,
                );
                let _ = finished.send(());
                out
            });
            let mut failed = None;
            while let Err(RecvTimeoutError::Timeout) = wait.recv_timeout(Duration::from_millis(100))
            {
                let keep_going = Python::with_gil(|py| -> PyResult<()> {
                    if let Some(cb) = &progress {
                        cb.bind(py).call1((done.load(Ordering::Relaxed),))?;
                    }
                    py.check_signals()
                });
                if let Err(e) = keep_going {
                    // Ctrl-C, or the progress callback raised: no further run starts.
                    stop.store(true, Ordering::Relaxed);
                    failed = Some(e);
                    break;
                }
            }
            (worker.join().expect("sweep worker panicked"), failed)
        })
    });
    if let Some(e) = failed {
        return Err(e);
    }
    py.check_signals()?;
    if let Some(cb) = &progress {
        cb.bind(py).call1((done.load(Ordering::Relaxed),))?;
    }
    let out = PyList::empty(py);
    for r in results.map_err(value_error)? {
        out.append(run_dict(py, r.map_err(value_error)?, opts)?)?;
    }
    Ok(out)
}

fn telemetry_from(id: u32, tick: u64, t: f64, row: &[f64]) -> PyResult<Telemetry> {
    let k = own_row(id, row)?;
    Ok(Telemetry {
        id,
        tick,
        t,
        pos: k.pos,
        vel: k.vel,
        phi_r: k.phi_r,
    })
}

/// The run summary fed one control tick at a time (the sim process's side of the engine's).
#[pyclass(module = "flockz._core")]
struct RunSummary {
    acc: SummaryAccumulator,
}

#[pymethods]
impl RunSummary {
    #[new]
    fn new(agents: usize, t_skip: f64, d_col: f64) -> Self {
        RunSummary {
            acc: SummaryAccumulator::new(agents, t_skip, d_col),
        }
    }

    /// Account the metrics (P, D, d_min, milling) of the tick at time `now`.
    fn add(&mut self, now: f64, pol: f64, disp: f64, dmin: f64, mill: f64) {
        self.acc.add(now, pol, disp, dmin, mill);
    }

    /// Ticks accounted so far (those at or after `T_skip`).
    #[getter]
    fn samples(&self) -> usize {
        self.acc.samples()
    }

    /// The summary dict, as `simulate` returns it.
    fn finish<'py>(
        &self,
        py: Python<'py>,
        duration: f64,
        seed: u64,
        final_g_ali: f64,
        final_g_att: f64,
    ) -> PyResult<Bound<'py, PyDict>> {
        summary_dict(
            py,
            &self.acc.finish(duration, seed, final_g_ali, final_g_att),
        )
    }
}

/// The simulator's side of a run (the `sim-node` process): truth, dynamics, intruders, schedule.
#[pyclass(module = "flockz._core")]
struct Sim {
    world: World,
    ticks: u64,
}

#[pymethods]
impl Sim {
    #[new]
    fn new(scenario_json: &str, seed: u64) -> PyResult<Self> {
        let sc = Scenario::from_json(scenario_json).map_err(value_error)?;
        Ok(Sim {
            ticks: sc.ticks(),
            world: World::new(&sc, seed).map_err(value_error)?,
        })
    }

    #[getter]
    fn tick(&self) -> u64 {
        self.world.tick
    }

    #[getter]
    fn time(&self) -> f64 {
        self.world.time()
    }

    /// Control ticks of the whole run.
    #[getter]
    fn ticks(&self) -> u64 {
        self.ticks
    }

    #[getter]
    fn agents(&self) -> usize {
        self.world.n()
    }

    fn params_json(&self) -> String {
        self.world.params.to_json()
    }

    /// Apply the schedule's events due at this tick; returns [(param, value)].
    fn apply_schedule(&mut self) -> Vec<(String, f64)> {
        self.world.apply_schedule()
    }

    /// Telemetry of every vehicle at this tick, (N, 7) = [x, y, z, vx, vy, vz, phi_r].
    fn telemetry<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let n = self.world.n();
        let flat: Vec<f64> = (0..n).flat_map(|i| self.world.telemetry(i).row()).collect();
        array(py, flat, [n, 7])
    }

    /// Intruders as (K, 7) = [x, y, z, vx, vy, vz, active], with their approach indices.
    fn intruders<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyAny>, Vec<i64>)> {
        let tracks = self.world.intruder_tracks();
        let flat: Vec<f64> = tracks.iter().flat_map(|k| k.row).collect();
        let approach: Vec<i64> = tracks.iter().map(|k| k.approach).collect();
        Ok((array(py, flat, [tracks.len(), 7])?, approach))
    }

    /// Positions of the intruders in flight, (K, 3): what agents react to.
    fn intruder_positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let pos = self.world.intruder_positions();
        let rows = pos.len();
        array(
            py,
            pos.iter().flat_map(|p| [p.x, p.y, p.z]).collect(),
            [rows, 3],
        )
    }

    /// True state: (pos (N,3), ground velocity (N,3), phi_r (N,)).
    fn truth<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let n = self.world.n();
        let pos = self
            .world
            .positions()
            .iter()
            .flat_map(|p| [p.x, p.y, p.z])
            .collect();
        let vel = self
            .world
            .ground_velocities()
            .iter()
            .flat_map(|p| [p.x, p.y, p.z])
            .collect();
        let phi = self.world.vehicles.iter().map(|v| v.phi_r).collect();
        Ok((
            array(py, pos, [n, 3])?,
            array(py, vel, [n, 3])?,
            array(py, phi, [n])?,
        ))
    }

    /// Polarization, dispersion, minimum distance and milling of the true state.
    fn metrics(&self) -> (f64, f64, f64, f64) {
        let m = metrics::TickMetrics::of(&self.world.positions(), &self.world.ground_velocities());
        (m.polarization, m.dispersion, m.min_distance, m.milling)
    }

    /// Integrate to the next tick with commands (N, 3) = [omega, v_cmd, vz_cmd].
    fn step(&mut self, commands: PyReadonlyArray2<'_, f64>) -> PyResult<()> {
        let c = commands.as_array();
        if c.nrows() != self.world.n() || c.ncols() != 3 {
            return Err(PyValueError::new_err(format!(
                "commands must be ({}, 3), got {:?}",
                self.world.n(),
                c.shape()
            )));
        }
        let mut cmds = Vec::with_capacity(c.nrows());
        for row in c.rows() {
            let row = row.to_vec();
            finite(&row, "command")?;
            cmds.push(Decision {
                omega: row[0],
                v_cmd: row[1],
                vz_cmd: row[2],
                ..Decision::default()
            });
        }
        self.world.step(&cmds);
        Ok(())
    }
}

/// One agent's brain (the `agent` process): its inbox, link-model receiver and decision.
#[pyclass(module = "flockz._core")]
struct Agent {
    brain: AgentBrain,
    params: Params,
    inbox: Inbox,
    n_agents: u32,
}

/// The link model's verdict on a message offered at `now`, by the name the agent counts it under.
fn verdict(fate: Option<Fate>, now: f64) -> &'static str {
    match fate {
        None => "ignored",
        Some(Fate::Delivered { at }) if at <= now + crate::link::TIME_EPS => "delivered",
        Some(Fate::Delivered { .. }) => "pending",
        Some(Fate::Lost) => "lost",
        Some(Fate::OutOfRange) => "out_of_range",
    }
}

#[pymethods]
impl Agent {
    /// Agent `id` of a run of `n_agents` agents and `ticks` control ticks of `dt_c` s.
    #[new]
    fn new(
        id: u32,
        seed: u64,
        params_json: &str,
        n_agents: u32,
        ticks: u64,
        dt_c: f64,
    ) -> PyResult<Self> {
        if id >= n_agents {
            return Err(PyValueError::new_err(format!(
                "agent id {id} is not in [0, {n_agents})"
            )));
        }
        if !(dt_c.is_finite() && dt_c > 0.0) {
            return Err(PyValueError::new_err(format!(
                "dt_c must be > 0, not {dt_c}"
            )));
        }
        Ok(Agent {
            brain: AgentBrain::new(id, seed),
            params: Params::from_json(params_json).map_err(value_error)?,
            inbox: Inbox::new(id, ticks, dt_c),
            n_agents,
        })
    }

    #[getter]
    fn id(&self) -> u32 {
        self.brain.id
    }

    fn params_json(&self) -> String {
        self.params.to_json()
    }

    /// Set a schedulable parameter (a `params` message); refuses unknown names and bad values.
    fn set_param(&mut self, name: &str, value: f64) -> PyResult<()> {
        self.params.set(name, value).map_err(value_error)
    }

    /// The state broadcast for telemetry (7,) at `tick`, `t`: (seq, row) or None off-period.
    fn broadcast(
        &self,
        tick: u64,
        t: f64,
        telemetry: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<Option<u64>> {
        let tel = telemetry_from(self.brain.id, tick, t, telemetry.as_slice()?)?;
        Ok(self.brain.broadcast(&tel, &self.params).map(|m| m.seq))
    }

    /// A peer's state broadcast reached this agent at `now`; returns the link model's verdict:
    /// "delivered", "pending", "lost", "out_of_range" or "ignored" (own or already seen).
    #[allow(clippy::too_many_arguments)]
    fn receive(
        &mut self,
        id: u32,
        seq: u64,
        tick: u64,
        t: f64,
        state: PyReadonlyArray1<'_, f64>,
        my_pos: PyReadonlyArray1<'_, f64>,
        now: f64,
    ) -> PyResult<&'static str> {
        let k = own_row(id, state.as_slice()?)?;
        let me = vec3(my_pos.as_slice()?, "my_pos")?;
        finite(me.as_slice(), "my_pos")?;
        if !t.is_finite() || !now.is_finite() {
            return Err(PyValueError::new_err("times must be finite"));
        }
        let msg = StateMsg {
            id,
            seq,
            tick,
            t,
            pos: k.pos,
            vel: k.vel,
            phi_r: k.phi_r,
        };
        Ok(verdict(
            self.brain.receive(&msg, &me, now, &self.params),
            now,
        ))
    }

    /// None if a message stamped `tick`, `t` belongs to this run, else why not: "tick_range"
    /// or "inconsistent_time" (see `inbox.rs`).
    fn timely(&self, tick: u64, t: f64) -> Option<&'static str> {
        self.inbox.timely(tick, t).err().map(|r| r.reason())
    }

    /// The replay guard of state broadcasts: whether `seq` from `sender` is new (then noted).
    fn accept_seq(&mut self, sender: u32, seq: u64) -> bool {
        self.inbox.accept_seq(sender, seq)
    }

    /// The whole receive path of a peer's state broadcast heard on `key`, in one call: read it
    /// (`wire.rs`), admit it (`inbox.rs`) and, when `my_pos` is known, offer it to the link model
    /// at `now`. Returns None when the fast reader does not vouch for the payload (the caller
    /// decodes it strictly, then calls `timely`, `accept_seq` and `receive`); else a refusal
    /// ("tick_range", "inconsistent_time", "own", "replayed_seq"), "not_flying" (admitted, but
    /// no own position to judge the range yet) or the link model's verdict, as `receive` names it.
    fn hear_state(
        &mut self,
        key: &str,
        payload: &[u8],
        my_pos: Option<(f64, f64, f64)>,
        now: f64,
    ) -> PyResult<Option<&'static str>> {
        let Some(msg) = crate::wire::decode_state(key, payload, Some(self.n_agents)) else {
            return Ok(None);
        };
        if let Err(refusal) = self.inbox.admit(&msg) {
            return Ok(Some(refusal.reason()));
        }
        let Some((x, y, z)) = my_pos else {
            return Ok(Some("not_flying"));
        };
        let me = Vector3::new(x, y, z);
        finite(me.as_slice(), "my_pos")?;
        if !now.is_finite() {
            return Err(PyValueError::new_err("times must be finite"));
        }
        Ok(Some(verdict(
            self.brain.receive(&msg, &me, now, &self.params),
            now,
        )))
    }

    /// Decide for telemetry (7,) at `tick`, `t` with intruders (K, 3): (omega, v_cmd, vz_cmd).
    fn decide(
        &mut self,
        tick: u64,
        t: f64,
        telemetry: PyReadonlyArray1<'_, f64>,
        intruders: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<(f64, f64, f64)> {
        let tel = telemetry_from(self.brain.id, tick, t, telemetry.as_slice()?)?;
        let view = intruders.as_array();
        let mut intr = Vec::with_capacity(view.nrows());
        for row in view.rows() {
            let row = row.to_vec();
            finite(&row, "intruder")?;
            intr.push(vec3(&row, "intruder")?);
        }
        let d = self.brain.decide(&tel, &intr, &self.params);
        Ok((d.omega, d.v_cmd, d.vz_cmd))
    }

    /// Neighbours chosen at the last decision and their influences.
    fn chosen(&self) -> (Vec<u32>, Vec<f64>) {
        self.brain
            .chosen()
            .iter()
            .map(|c| (c.id, c.influence()))
            .unzip()
    }

    /// This agent's diagnostics (`Diag`) of tick `tick` as JSON bytes (`AgentBrain::diagnostics`).
    fn diagnostics<'py>(
        &self,
        py: Python<'py>,
        tick: u64,
        t: f64,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let text = self
            .brain
            .diagnostics(tick, t)
            .map_err(|e| PyValueError::new_err(format!("non-finite {} in diagnostics", e.0)))?;
        Ok(PyBytes::new(py, text.as_bytes()))
    }

    /// Ids of the peers currently known.
    fn known_ids(&self) -> Vec<u32> {
        self.brain.known_ids()
    }

    /// {peer: (delivered, dropped, late, stale)} for every link into this agent.
    fn link_counters(&self) -> Vec<(u32, u64, u64, u64, u64)> {
        self.brain
            .link_counters()
            .into_iter()
            .map(|(id, c)| (id, c.delivered, c.dropped, c.late, c.stale))
            .collect()
    }
}

#[pymodule]
#[pyo3(name = "_core")]
fn core_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    // How a sweep groups its runs: this many at once side by side, for swarms up to this size.
    m.add("SIDE_BY_SIDE_RUNS", crate::run_lanes::RUNS)?;
    m.add("SIDE_BY_SIDE_MAX_AGENTS", crate::run_lanes::MAX_AGENTS)?;
    m.add_function(wrap_pyfunction!(default_params_json, m)?)?;
    m.add_function(wrap_pyfunction!(decode_state, m)?)?;
    m.add_function(wrap_pyfunction!(check_scenario_json, m)?)?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(sweep, m)?)?;
    m.add_function(wrap_pyfunction!(pair_interaction_ns, m)?)?;
    m.add_function(wrap_pyfunction!(pair_interaction_ns_reference, m)?)?;
    m.add_function(wrap_pyfunction!(swarm_pair_ns, m)?)?;
    m.add_function(wrap_pyfunction!(lane_copies, m)?)?;
    m.add_function(wrap_pyfunction!(agent_steps_per_s, m)?)?;
    m.add_class::<Model>()?;
    m.add_class::<Sim>()?;
    m.add_class::<RunSummary>()?;
    m.add_class::<Agent>()?;
    Ok(())
}
