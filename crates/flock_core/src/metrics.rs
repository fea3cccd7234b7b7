//! Collective metrics (docs/model.md section 7, paper eqs. 21-23): polarization, dispersion, minimum
//! distance, susceptibility, collisions, and the milling parameter.

use nalgebra::Vector3;

use crate::geometry::norm2;

/// Polarization `P = |sum_i v_i / |v_i|| / N` (3D unit velocities; an agent at rest counts as 0).
pub fn polarization(vel: &[Vector3<f64>]) -> f64 {
    if vel.is_empty() {
        return 0.0;
    }
    let mut sum = Vector3::zeros();
    for v in vel {
        let n = v.norm();
        if n > 0.0 {
            sum += v / n;
        }
    }
    sum.norm() / vel.len() as f64
}

/// Barycentre `u_B`.
pub fn barycentre(pos: &[Vector3<f64>]) -> Vector3<f64> {
    if pos.is_empty() {
        return Vector3::zeros();
    }
    pos.iter().sum::<Vector3<f64>>() / pos.len() as f64
}

/// Dispersion `D = sqrt(mean_i |u_i - u_B|^2)`.
pub fn dispersion(pos: &[Vector3<f64>]) -> f64 {
    if pos.is_empty() {
        return 0.0;
    }
    let b = barycentre(pos);
    (pos.iter().map(|u| (u - b).norm_squared()).sum::<f64>() / pos.len() as f64).sqrt()
}

/// Milling `M = |sum_i ((u_i - u_B) x v_i)_z / (|u_i - u_B|_h |v_i|_h)| / N`: 1 for a mill rotating
/// around its barycentre, near 0 for a school or a disordered swarm.
pub fn milling(pos: &[Vector3<f64>], vel: &[Vector3<f64>]) -> f64 {
    if pos.is_empty() {
        return 0.0;
    }
    let b = barycentre(pos);
    let mut sum = 0.0;
    for (u, v) in pos.iter().zip(vel) {
        let (rx, ry) = (u.x - b.x, u.y - b.y);
        let norm = norm2(rx, ry) * norm2(v.x, v.y);
        if norm > 0.0 {
            sum += (rx * v.y - ry * v.x) / norm;
        }
    }
    sum.abs() / pos.len() as f64
}

/// The largest group [`min_distance`] scans pair by pair.
const MIN_DISTANCE_SCAN_MAX: usize = 64;

/// Minimum 3D distance between two agents, `d_min = min_{i<j} |u_i - u_j|`.
///
/// Small groups are scanned pair by pair. Large ones are sorted into a grid of cells of side
/// `cell`: any pair closer than `cell` lies in the same or adjacent cells, so the grid answer is
/// exact whenever it is below `cell`; otherwise the full scan is the fallback.
pub fn min_distance(pos: &[Vector3<f64>]) -> f64 {
    if pos.len() < 2 {
        return f64::INFINITY;
    }
    if pos.len() <= MIN_DISTANCE_SCAN_MAX {
        return min_distance_scan(pos);
    }
    let cell = 4.0;
    let key = |u: &Vector3<f64>| ((u.x / cell).floor() as i64, (u.y / cell).floor() as i64);
    let mut sorted: Vec<((i64, i64), usize)> =
        pos.iter().enumerate().map(|(i, u)| (key(u), i)).collect();
    sorted.sort_unstable();
    let mut best2 = f64::INFINITY;
    for (a, &((cx, cy), i)) in sorted.iter().enumerate() {
        for &(c, j) in &sorted[a + 1..] {
            if c != (cx, cy) {
                break;
            }
            best2 = best2.min((pos[i] - pos[j]).norm_squared());
        }
        // Half of the eight neighbouring cells: the other half sees this pair from its side.
        for target in [
            (cx, cy + 1),
            (cx + 1, cy - 1),
            (cx + 1, cy),
            (cx + 1, cy + 1),
        ] {
            let start = sorted.partition_point(|e| e.0 < target);
            for &(c, j) in &sorted[start..] {
                if c != target {
                    break;
                }
                best2 = best2.min((pos[i] - pos[j]).norm_squared());
            }
        }
    }
    let best = best2.sqrt();
    if best < cell {
        best
    } else {
        min_distance_scan(pos)
    }
}

fn min_distance_scan(pos: &[Vector3<f64>]) -> f64 {
    let mut best2 = f64::INFINITY;
    for i in 0..pos.len() {
        for j in i + 1..pos.len() {
            best2 = best2.min((pos[i] - pos[j]).norm_squared());
        }
    }
    best2.sqrt()
}

/// The largest swarm [`side_by_side`] takes: [`min_distance`] scans pair by pair up to this size.
pub const SIDE_BY_SIDE_MAX: usize = MIN_DISTANCE_SCAN_MAX;

/// The metrics of one tick that the run summary and the recorded series read.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TickMetrics {
    pub polarization: f64,
    pub dispersion: f64,
    pub min_distance: f64,
    pub milling: f64,
}

impl TickMetrics {
    /// [`polarization`], [`dispersion`], [`min_distance`] and [`milling`] of one swarm.
    pub fn of(pos: &[Vector3<f64>], vel: &[Vector3<f64>]) -> Self {
        TickMetrics {
            polarization: polarization(vel),
            dispersion: dispersion(pos),
            min_distance: min_distance(pos),
            milling: milling(pos, vel),
        }
    }
}

/// [`TickMetrics::of`] for `L` swarms of one size at once, one to a lane (runs side by side):
/// `pos[i][axis][lane]` and `vel[i][axis][lane]` are agent i's position and velocity in each.
/// Every lane gets, bit for bit, what its swarm gets alone: the same IEEE operations in the same
/// order (nalgebra's norms are `(x x + y y) + z z`, its sums start from zero, `f64::sum` from
/// -0), with selections where the scalar code branches. At most [`SIDE_BY_SIDE_MAX`] agents.
pub fn side_by_side<const L: usize>(
    pos: &[[[f64; L]; 3]],
    vel: &[[[f64; L]; 3]],
) -> [TickMetrics; L] {
    assert_eq!(pos.len(), vel.len(), "one velocity per position");
    assert!(
        pos.len() <= SIDE_BY_SIDE_MAX,
        "at most {SIDE_BY_SIDE_MAX} agents side by side"
    );
    if pos.is_empty() {
        return [TickMetrics::of(&[], &[]); L];
    }
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { side_by_side_avx2(pos, vel) };
        }
    }
    lanes(pos, vel)
}

/// [`lanes`] compiled for AVX2, where the compiler keeps each quantity's four lanes in one
/// register (no fused multiply-add: Rust never contracts, so the bits are the portable code's).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn side_by_side_avx2<const L: usize>(
    pos: &[[[f64; L]; 3]],
    vel: &[[[f64; L]; 3]],
) -> [TickMetrics; L] {
    lanes(pos, vel)
}

/// `(x x + y y) + z z` in every lane: nalgebra's `norm_squared` of a 3-vector.
#[inline(always)]
fn norm_squared_lanes<const L: usize>(x: [f64; L], y: [f64; L], z: [f64; L]) -> [f64; L] {
    std::array::from_fn(|r| x[r] * x[r] + y[r] * y[r] + z[r] * z[r])
}

/// `a - b` in every lane.
#[inline(always)]
fn sub_lanes<const L: usize>(a: [f64; L], b: [f64; L]) -> [f64; L] {
    std::array::from_fn(|r| a[r] - b[r])
}

/// [`barycentre`] in every lane (of a non-empty swarm).
#[inline(always)]
fn barycentre_lanes<const L: usize>(pos: &[[[f64; L]; 3]]) -> [[f64; L]; 3] {
    let mut sum = [[0.0; L]; 3];
    for u in pos {
        for a in 0..3 {
            sum[a] = std::array::from_fn(|r| sum[a][r] + u[a][r]);
        }
    }
    let n = pos.len() as f64;
    sum.map(|s| s.map(|x| x / n))
}

/// The four metrics lane by lane, in the operations of the scalar functions (a non-empty swarm).
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn lanes<const L: usize>(pos: &[[[f64; L]; 3]], vel: &[[[f64; L]; 3]]) -> [TickMetrics; L] {
    let n = pos.len() as f64;
    // Polarization: the sum of unit velocities, an agent at rest left out (as adding +0 leaves
    // a sum that starts at +0 unchanged: it is never -0).
    let mut sum = [[0.0; L]; 3];
    for v in vel {
        let squared = norm_squared_lanes(v[0], v[1], v[2]);
        let norm: [f64; L] = std::array::from_fn(|r| squared[r].sqrt());
        let unit = |a: usize| -> [f64; L] {
            std::array::from_fn(|r| {
                if norm[r] > 0.0 {
                    v[a][r] / norm[r]
                } else {
                    0.0
                }
            })
        };
        let (ux, uy, uz) = (unit(0), unit(1), unit(2));
        sum[0] = std::array::from_fn(|r| sum[0][r] + ux[r]);
        sum[1] = std::array::from_fn(|r| sum[1][r] + uy[r]);
        sum[2] = std::array::from_fn(|r| sum[2][r] + uz[r]);
    }
    let pol = norm_squared_lanes(sum[0], sum[1], sum[2]).map(|s| s.sqrt() / n);
    // Dispersion.
    let b = barycentre_lanes(pos);
    let mut spread = [-0.0; L];
    for u in pos {
        let d2 = norm_squared_lanes(
            sub_lanes(u[0], b[0]),
            sub_lanes(u[1], b[1]),
            sub_lanes(u[2], b[2]),
        );
        spread = std::array::from_fn(|r| spread[r] + d2[r]);
    }
    let disp = spread.map(|s| (s / n).sqrt());
    // Minimum distance, pair by pair; `f64::min` with a squared distance, never NaN-first.
    let mut best2 = [f64::INFINITY; L];
    for i in 0..pos.len() {
        for j in i + 1..pos.len() {
            let (p, q) = (&pos[i], &pos[j]);
            let d2 = norm_squared_lanes(
                sub_lanes(p[0], q[0]),
                sub_lanes(p[1], q[1]),
                sub_lanes(p[2], q[2]),
            );
            best2 = std::array::from_fn(|r| if d2[r] < best2[r] { d2[r] } else { best2[r] });
        }
    }
    // Milling around the same barycentre.
    let mut turn = [0.0; L];
    for (u, v) in pos.iter().zip(vel) {
        let (rx, ry) = (sub_lanes(u[0], b[0]), sub_lanes(u[1], b[1]));
        let norm: [f64; L] = std::array::from_fn(|r| norm2(rx[r], ry[r]) * norm2(v[0][r], v[1][r]));
        let added: [f64; L] =
            std::array::from_fn(|r| turn[r] + (rx[r] * v[1][r] - ry[r] * v[0][r]) / norm[r]);
        turn = std::array::from_fn(|r| if norm[r] > 0.0 { added[r] } else { turn[r] });
    }
    std::array::from_fn(|r| TickMetrics {
        polarization: pol[r],
        dispersion: disp[r],
        min_distance: best2[r].sqrt(),
        milling: turn[r].abs() / n,
    })
}

/// Susceptibility of the polarization `chi_P = N (<P^2> - <P>^2)` over a series of P.
pub fn susceptibility(p: &[f64], n_agents: usize) -> f64 {
    if p.is_empty() {
        return f64::NAN;
    }
    let n = p.len() as f64;
    let mean = p.iter().sum::<f64>() / n;
    let var = p.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    n_agents as f64 * var
}

/// Polarization of random headings, `P0 = 0.5 sqrt(pi / N)`.
pub fn random_heading_polarization(n_agents: usize) -> f64 {
    0.5 * (std::f64::consts::PI / n_agents as f64).sqrt()
}

#[cfg(test)]
// The tests compare with the C library's functions: an independent implementation.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;

    #[test]
    fn aligned_agents_are_fully_polarized_and_opposed_ones_not() {
        let same = vec![Vector3::new(1.0, 0.0, 0.0); 5];
        assert!((polarization(&same) - 1.0).abs() < 1e-15);
        let opposed = vec![Vector3::new(1.0, 0.0, 0.0), Vector3::new(-2.0, 0.0, 0.0)];
        assert!(polarization(&opposed).abs() < 1e-15);
    }

    #[test]
    fn dispersion_of_two_points_is_half_their_distance() {
        let pos = vec![Vector3::new(0.0, 0.0, 0.0), Vector3::new(4.0, 0.0, 0.0)];
        assert!((dispersion(&pos) - 2.0).abs() < 1e-15);
    }

    #[test]
    fn grid_min_distance_equals_the_full_scan() {
        use crate::rng::{Draws, Purpose};
        for (trial, spread) in [(0u64, 30.0), (1, 300.0), (2, 3000.0)] {
            let pos: Vec<Vector3<f64>> = (0..500)
                .map(|i| {
                    let mut d = Draws::at(trial, Purpose::Init, i, 0, 0);
                    Vector3::new(
                        spread * d.uniform(),
                        spread * d.uniform(),
                        10.0 * d.uniform(),
                    )
                })
                .collect();
            assert_eq!(min_distance(&pos), min_distance_scan(&pos));
        }
    }

    #[test]
    fn a_rotating_ring_mills() {
        let n = 12;
        let (pos, vel): (Vec<_>, Vec<_>) = (0..n)
            .map(|i| {
                let a = i as f64 * std::f64::consts::TAU / n as f64;
                (
                    Vector3::new(5.0 * a.cos(), 5.0 * a.sin(), 10.0),
                    Vector3::new(-a.sin(), a.cos(), 0.0),
                )
            })
            .unzip();
        assert!((milling(&pos, &vel) - 1.0).abs() < 1e-12);
        assert!(polarization(&vel) < 1e-12);
    }

    use proptest::strategy::Strategy;

    /// A coordinate: often on a coarse grid (so that agents coincide, in one axis or all
    /// three), sometimes zero, small or large.
    fn coordinate() -> impl proptest::strategy::Strategy<Value = f64> {
        use proptest::prelude::*;
        prop_oneof![
            (-3i32..3).prop_map(f64::from),
            Just(0.0),
            Just(-0.0),
            -50.0..50.0f64,
            -1e-9..1e-9f64,
            -1e12..1e12f64,
        ]
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(1000))]

        /// Four swarms side by side, each lane its own swarm, get the metrics each gets alone,
        /// bit for bit, in the AVX2 copy (where the CPU has it) and the portable one: agents at
        /// rest, coincident, moving only vertically, at large and small distances included.
        #[test]
        fn metrics_side_by_side_give_each_swarms_own_bits(
            swarms in (1usize..=SIDE_BY_SIDE_MAX).prop_flat_map(|n| proptest::collection::vec(
                proptest::collection::vec(
                    (proptest::array::uniform3(coordinate()), proptest::array::uniform3(coordinate())),
                    n,
                ),
                4,
            )),
        ) {
            use proptest::prelude::*;
            let n = swarms[0].len();
            let mut pos = vec![[[0.0; 4]; 3]; n];
            let mut vel = vec![[[0.0; 4]; 3]; n];
            for (r, swarm) in swarms.iter().enumerate() {
                for (i, (u, v)) in swarm.iter().enumerate() {
                    for a in 0..3 {
                        pos[i][a][r] = u[a];
                        vel[i][a][r] = v[a];
                    }
                }
            }
            let bits = |m: &TickMetrics| {
                [m.polarization, m.dispersion, m.min_distance, m.milling].map(f64::to_bits)
            };
            let both = [side_by_side(&pos, &vel), lanes(&pos, &vel)];
            for (r, swarm) in swarms.iter().enumerate() {
                let (u, v): (Vec<_>, Vec<_>) = swarm
                    .iter()
                    .map(|(u, v)| (Vector3::from(*u), Vector3::from(*v)))
                    .unzip();
                let alone = TickMetrics::of(&u, &v);
                for got in &both {
                    prop_assert_eq!(bits(&got[r]), bits(&alone), "lane {}: {:?} against {:?}", r, got[r], alone);
                }
            }
        }
    }

    #[test]
    fn random_headings_give_p0() {
        assert!((random_heading_polarization(10) - 0.2802).abs() < 1e-4);
    }
}
