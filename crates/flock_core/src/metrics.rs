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

/// Minimum 3D distance between two agents, `d_min = min_{i<j} |u_i - u_j|`.
///
/// Small groups are scanned pair by pair. Large ones are sorted into a grid of cells of side
/// `cell`: any pair closer than `cell` lies in the same or adjacent cells, so the grid answer is
/// exact whenever it is below `cell`; otherwise the full scan is the fallback.
pub fn min_distance(pos: &[Vector3<f64>]) -> f64 {
    const SMALL: usize = 64;
    if pos.len() < 2 {
        return f64::INFINITY;
    }
    if pos.len() <= SMALL {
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

    #[test]
    fn random_headings_give_p0() {
        assert!((random_heading_polarization(10) - 0.2802).abs() < 1e-4);
    }
}
