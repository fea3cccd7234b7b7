//! A fixed workload for profilers (`perf record`, `valgrind --tool=callgrind`): the bench's
//! N = 10, 20 Hz, no-arena run, without Python in the picture.

use flock_core::{simulate, Params, RunOptions, Scenario};

fn main() {
    let p = Params { arena: false, dt_c: 0.05, h: 0.05, t_share: 0.05, ..Params::default() };
    let sc = Scenario::steady(10, 2000.0, p);
    let start = std::time::Instant::now();
    let run = simulate(&sc, 1, RunOptions { states: false, metrics: false, full_links: false }).expect("valid scenario");
    let dt = start.elapsed().as_secs_f64();
    println!("mean P {:.3}; {:.3e} agent-steps/s", run.summary.mean_p, 10.0 * 40000.0 / dt);
}
