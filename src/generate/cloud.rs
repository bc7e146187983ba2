//! The index work of the PointNet++ set abstraction (farthest-point sampling and ball
//! query), done once per object cloud in plain Rust: the network then only gathers, runs its
//! shared MLPs and max-pools. Deterministic: FPS starts at the point farthest from the
//! cloud's centroid; the ball query takes the nearest points; so the result does not depend
//! on the order of the points (up to exact ties in distance).

/// Two set-abstraction levels over one object's cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct Grouping {
    /// Level-1 centres.
    pub c1: usize,
    /// Level 1: for each of `c1` centres, `n1` neighbours' positions relative to the centre,
    /// divided by the radius (`c1 * n1 * 3`).
    pub rel1: Vec<f32>,
    /// Level 2: for each of `c2` centres (a subset of the level-1 centres), the indices of
    /// `n2` level-1 centres (`c2 * n2`, into this object's `c1` centres).
    pub idx2: Vec<usize>,
    /// Their positions relative to the level-2 centre, divided by the radius (`c2 * n2 * 3`).
    pub rel2: Vec<f32>,
    /// The level-2 centres (`c2 * 3`, the cloud's coordinates).
    pub centres2: Vec<f32>,
}

/// The sizes of the two levels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroupingSpec {
    /// Level-1 centres.
    pub c1: usize,
    /// Neighbours per level-1 centre.
    pub n1: usize,
    /// Level-1 ball radius (cloud units).
    pub r1: f32,
    /// Level-2 centres (the object's tokens).
    pub c2: usize,
    /// Neighbours per level-2 centre.
    pub n2: usize,
    /// Level-2 ball radius.
    pub r2: f32,
}

/// `k` indices of `points` by farthest-point sampling (`k` at most the number of points;
/// fewer points than `k` repeat the sequence).
pub fn farthest_points(points: &[[f32; 3]], k: usize) -> Vec<usize> {
    let n = points.len();
    if n == 0 || k == 0 {
        return Vec::new();
    }
    let mut c = [0f32; 3];
    for p in points {
        for a in 0..3 {
            c[a] += p[a] / n as f32;
        }
    }
    let d2 = |a: &[f32; 3], b: &[f32; 3]| {
        (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
    };
    let first = argmax((0..n).map(|i| d2(&points[i], &c)));
    let mut out = vec![first];
    let mut near: Vec<f32> = points.iter().map(|p| d2(p, &points[first])).collect();
    while out.len() < k.min(n) {
        let next = argmax(near.iter().copied());
        out.push(next);
        for (i, p) in points.iter().enumerate() {
            near[i] = near[i].min(d2(p, &points[next]));
        }
    }
    let m = out.len();
    (0..k).map(|i| out[i % m]).collect()
}

/// The index of the largest value (the first of equals).
fn argmax(values: impl Iterator<Item = f32>) -> usize {
    let mut best = (0, f32::NEG_INFINITY);
    for (i, v) in values.enumerate() {
        if v > best.1 {
            best = (i, v);
        }
    }
    best.0
}

/// For `centre`, the `k` points of `points` nearest to it within `radius` (the nearest one
/// when none is within; repeated in order to fill `k`): PointNet++'s ball query, made
/// independent of the order of the points (ties go to the smaller coordinates).
pub fn ball_query(points: &[[f32; 3]], centre: &[f32; 3], radius: f32, k: usize) -> Vec<usize> {
    let r2 = radius * radius;
    let d2 = |p: &[f32; 3]| {
        (p[0] - centre[0]).powi(2) + (p[1] - centre[1]).powi(2) + (p[2] - centre[2]).powi(2)
    };
    let key = |i: usize| (d2(&points[i]), points[i]);
    let mut near: Vec<usize> = (0..points.len())
        .filter(|&i| d2(&points[i]) <= r2)
        .collect();
    if near.is_empty() {
        near = (0..points.len()).collect();
        near.sort_by(|&a, &b| {
            key(a)
                .partial_cmp(&key(b))
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        near.truncate(1);
    } else {
        near.sort_by(|&a, &b| {
            key(a)
                .partial_cmp(&key(b))
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        near.truncate(k);
    }
    let m = near.len();
    (0..k).map(|i| near[i % m]).collect()
}

/// Both levels of one cloud.
pub fn group(points: &[[f32; 3]], spec: &GroupingSpec) -> Grouping {
    let i1 = farthest_points(points, spec.c1);
    let centres1: Vec<[f32; 3]> = i1.iter().map(|&i| points[i]).collect();
    let mut rel1 = Vec::with_capacity(spec.c1 * spec.n1 * 3);
    for c in &centres1 {
        for j in ball_query(points, c, spec.r1, spec.n1) {
            for a in 0..3 {
                rel1.push((points[j][a] - c[a]) / spec.r1);
            }
        }
    }
    let i2 = farthest_points(&centres1, spec.c2);
    let (mut idx2, mut rel2, mut centres2) = (Vec::new(), Vec::new(), Vec::new());
    for &ci in &i2 {
        let c = centres1[ci];
        centres2.extend(c);
        for j in ball_query(&centres1, &c, spec.r2, spec.n2) {
            idx2.push(j);
            for a in 0..3 {
                rel2.push((centres1[j][a] - c[a]) / spec.r2);
            }
        }
    }
    Grouping {
        c1: spec.c1,
        rel1,
        idx2,
        rel2,
        centres2,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn farthest_points_spread_and_ball_query_stays_inside() {
        // A line of 11 points: FPS takes an end, then the other end, then the middle.
        let pts: Vec<[f32; 3]> = (0..11).map(|i| [i as f32, 0.0, 0.0]).collect();
        let f = farthest_points(&pts, 3);
        assert_eq!(f, vec![0, 10, 5]);
        let b = ball_query(&pts, &[5.0, 0.0, 0.0], 1.5, 4);
        assert_eq!(b, vec![5, 4, 6, 5]);
        // Nothing within the radius: the nearest point.
        assert_eq!(ball_query(&pts, &[20.0, 0.0, 0.0], 1.0, 2), vec![10, 10]);
        let g = group(
            &pts,
            &GroupingSpec {
                c1: 4,
                n1: 2,
                r1: 2.0,
                c2: 2,
                n2: 3,
                r2: 6.0,
            },
        );
        assert_eq!(g.rel1.len(), 4 * 2 * 3);
        assert_eq!(g.idx2.len(), 2 * 3);
        assert!(g.rel1.iter().chain(&g.rel2).all(|v| v.abs() <= 1.0));
    }
}
