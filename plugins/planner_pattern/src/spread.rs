//! The pattern's geometry, without Bevy: viewpoints spread over candidate positions by the angle
//! they subtend at the ROI, and a short order to visit them in.
//!
//! Every choice is a pure function of V^C, the ROI centre, the start and the view budget, with
//! ties broken by lattice order, so the pattern is the same on every run and never depends on
//! what the camera has seen.

use nalgebra::Vector3;

/// Lattice points per axis of V^C (corners included; [`nbv_sim::planner::camera_region_lattice`]):
/// 11³ = 1331 positions, 2–4 cm apart on the node trials' 0.39 × 0.2 × 0.3 m region.
pub const LATTICE_POINTS_PER_AXIS: usize = 11;

/// Up to this many views, the visiting order is the exact shortest open path (8! = 40 320
/// orders); above, nearest neighbour improved by 2-opt.
const EXACT_ORDER_UP_TO: usize = 8;

/// The angle (radians) between the directions from `centre` to `a` and to `b`.
pub fn angle_at(centre: &Vector3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    (a - centre).angle(&(b - centre))
}

/// The smallest angle at `centre` between `p` and any of `seen` (π with none).
pub fn min_angle(centre: &Vector3<f64>, p: &Vector3<f64>, seen: &[Vector3<f64>]) -> f64 {
    seen.iter().map(|q| angle_at(centre, p, q)).fold(std::f64::consts::PI, f64::min)
}

/// Candidates ranked by how far apart their view would be from every position of `seen`: the
/// smallest angle at `centre` to any of them, largest first (ties in candidate order).
pub fn ranked_by_spread(centre: &Vector3<f64>, candidates: &[Vector3<f64>], seen: &[Vector3<f64>]) -> Vec<usize> {
    let scores: Vec<f64> = candidates.iter().map(|p| min_angle(centre, p, seen)).collect();
    let mut order: Vec<usize> = (0..candidates.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    order
}

/// `count` positions of `candidates`, chosen one at a time (greedy farthest point on the
/// sphere of directions): each maximises the smallest angle at `centre` to `start` and to those
/// chosen before it.
pub fn spread(
    start: &Vector3<f64>,
    centre: &Vector3<f64>,
    candidates: &[Vector3<f64>],
    count: usize,
) -> Vec<Vector3<f64>> {
    let mut seen = vec![*start];
    let mut chosen = Vec::with_capacity(count);
    for _ in 0..count.min(candidates.len()) {
        let best = ranked_by_spread(centre, candidates, &seen)[0];
        seen.push(candidates[best]);
        chosen.push(candidates[best]);
    }
    chosen
}

/// Length (metres) of the open path from `start` through `points` in order.
pub fn path_length(start: &Vector3<f64>, points: &[Vector3<f64>]) -> f64 {
    let mut at = *start;
    points
        .iter()
        .map(|p| {
            let d = (p - at).norm();
            at = *p;
            d
        })
        .sum()
}

/// `points` in the order of a short open path from `start`: the shortest of all orders up to
/// eight points, nearest neighbour then 2-opt above (the first order found wins ties).
pub fn short_order(start: &Vector3<f64>, points: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
    if points.len() <= EXACT_ORDER_UP_TO {
        let mut best: (f64, Vec<usize>) = (f64::INFINITY, Vec::new());
        let mut order: Vec<usize> = (0..points.len()).collect();
        permutations(&mut order, 0, &mut |o| {
            let length = path_length(start, &o.iter().map(|&i| points[i]).collect::<Vec<_>>());
            if length < best.0 {
                best = (length, o.to_vec());
            }
        });
        return best.1.iter().map(|&i| points[i]).collect();
    }
    let mut left: Vec<Vector3<f64>> = points.to_vec();
    let mut path = Vec::with_capacity(points.len());
    let mut at = *start;
    while !left.is_empty() {
        let next = (0..left.len())
            .min_by(|&a, &b| (left[a] - at).norm().total_cmp(&(left[b] - at).norm()))
            .expect("not empty");
        at = left.remove(next);
        path.push(at);
    }
    // 2-opt on the open path: reverse a stretch while that shortens it.
    let mut improved = true;
    while improved {
        improved = false;
        for i in 0..path.len() {
            for j in i + 1..path.len() {
                let before = if i == 0 { *start } else { path[i - 1] };
                let old = (path[i] - before).norm() + path.get(j + 1).map_or(0.0, |n| (n - path[j]).norm());
                let new = (path[j] - before).norm() + path.get(j + 1).map_or(0.0, |n| (n - path[i]).norm());
                if new < old - 1e-12 {
                    path[i..=j].reverse();
                    improved = true;
                }
            }
        }
    }
    path
}

/// Calls `visit` with every permutation of `order[k..]` (Heap's order is not needed: any fixed
/// order of enumeration keeps the choice deterministic).
fn permutations(order: &mut [usize], k: usize, visit: &mut impl FnMut(&[usize])) {
    if k == order.len() {
        visit(order);
        return;
    }
    for i in k..order.len() {
        order.swap(k, i);
        permutations(order, k + 1, visit);
        order.swap(k, i);
    }
}

/// The next position of the pattern limited to moves of `max_move_m`: of the `candidates`
/// within that distance of `current`, those ranked by [`ranked_by_spread`] against every
/// position `seen` so far (`current` among them); empty when none is near enough.
pub fn local_ranked(
    current: &Vector3<f64>,
    centre: &Vector3<f64>,
    candidates: &[Vector3<f64>],
    seen: &[Vector3<f64>],
    max_move_m: f64,
) -> Vec<Vector3<f64>> {
    let near: Vec<Vector3<f64>> = candidates
        .iter()
        .filter(|p| (*p - current).norm() <= max_move_m && (*p - current).norm() > 1e-9)
        .copied()
        .collect();
    ranked_by_spread(centre, &near, seen).into_iter().map(|i| near[i]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Seen from the middle of a square's far side, the spread picks the square's corners
    /// first: they subtend the largest angles with the start and with one another.
    /// `n` points per axis over the box `[lo, hi]`.
    fn lattice(lo: &Vector3<f64>, hi: &Vector3<f64>, n: usize) -> Vec<Vector3<f64>> {
        let roi = nbv_core::grid::Roi { centre_m: Vector3::new(10.0, 0.0, 0.0), edge_m: 0.01 };
        let c = nbv_sim::planner::ViewConstraints { camera_min_m: *lo, camera_max_m: *hi, roi };
        nbv_sim::planner::camera_region_lattice(&c, n)
    }

    #[test]
    fn spread_views_take_the_extreme_directions_first() {
        let centre = Vector3::zeros();
        let start = Vector3::new(-1.0, 0.0, 0.0);
        let candidates = lattice(&Vector3::new(-1.0, -1.0, -1.0), &Vector3::new(-1.0, 1.0, 1.0), 5);
        let chosen = spread(&start, &centre, &candidates, 4);
        let mut corners: Vec<(i32, i32)> = chosen.iter().map(|p| (p.y.round() as i32, p.z.round() as i32)).collect();
        corners.sort();
        assert_eq!(corners, [(-1, -1), (-1, 1), (1, -1), (1, 1)]);
        // Each chosen view is at least as far from the rest as any candidate left over.
        let worst = (0..4).map(|i| {
            let others: Vec<_> =
                chosen.iter().enumerate().filter(|(j, _)| *j != i).map(|(_, p)| *p).chain([start]).collect();
            min_angle(&centre, &chosen[i], &others)
        });
        assert!(worst.fold(f64::INFINITY, f64::min) > 0.6);
    }

    #[test]
    fn the_short_order_is_the_shortest_open_path() {
        let start = Vector3::zeros();
        let points = [3.0, 1.0, 4.0, 2.0].map(|x| Vector3::new(x, 0.0, 0.0));
        let order = short_order(&start, &points);
        assert_eq!(order.iter().map(|p| p.x).collect::<Vec<_>>(), [1.0, 2.0, 3.0, 4.0]);
        assert_eq!(path_length(&start, &order), 4.0);
        // Above the exact limit: a zig-zag line is still walked end to end.
        let many: Vec<Vector3<f64>> =
            (1..=12).rev().map(|i| Vector3::new(i as f64, (i % 2) as f64 * 0.1, 0.0)).collect();
        let walked = short_order(&start, &many);
        assert!(path_length(&start, &walked) < 12.0 + 12.0 * 0.11, "{}", path_length(&start, &walked));
        assert!(walked.windows(2).all(|w| w[1].x > w[0].x));
    }

    #[test]
    fn local_moves_stay_within_reach_and_turn_away_from_what_was_seen() {
        let centre = Vector3::zeros();
        let candidates = lattice(&Vector3::new(-1.0, -0.5, -0.5), &Vector3::new(-1.0, 0.5, 0.5), 11);
        let current = Vector3::new(-1.0, 0.0, 0.0);
        let seen = [current, Vector3::new(-1.0, -0.1, 0.0)];
        let ranked = local_ranked(&current, &centre, &candidates, &seen, 0.1 + 1e-9);
        assert!(!ranked.is_empty() && ranked.iter().all(|p| (p - current).norm() <= 0.1 + 1e-9));
        assert!(
            ranked[0].y > -1e-9,
            "the best step turns away from the view already seen at y = -0.1: {:?}",
            ranked[0]
        );
        assert!(local_ranked(&current, &centre, &candidates, &seen, 0.05).is_empty());
    }
}
