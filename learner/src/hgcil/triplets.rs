//! Hierarchical goal-conditioned relabeling (paper section 4.3.2).

/// Indices `(t, t + min(w, W_m), t + w)` of the triplets `(p, p_l, p_h)` of one trajectory of `n`
/// poses `p_0 .. p_{n-1}`, for `w = 1 ..= W_s` and every `t` with `t + w <= n - 1` (the paper's
/// condition `t + w <= T` with 0-based indices). Ordered by `w`, then `t`.
pub fn triplet_indices(n: usize, w_s: usize, w_m: usize) -> Vec<(usize, usize, usize)> {
    let mut out = Vec::with_capacity(triplet_count(n, w_s));
    for w in 1..=w_s.min(n.saturating_sub(1)) {
        for t in 0..n - w {
            out.push((t, t + w.min(w_m), t + w));
        }
    }
    out
}

/// How many triplets a trajectory of `n` poses gives: `sum_{w=1}^{min(W_s, n-1)} (n - w)`.
pub fn triplet_count(n: usize, w_s: usize) -> usize {
    let m = w_s.min(n.saturating_sub(1));
    m * n - m * (m + 1) / 2
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_example_by_hand() {
        // n = 4, W_s = 2, W_m = 1: w = 1 -> (0,1,1) (1,2,2) (2,3,3); w = 2 -> (0,1,2) (1,2,3).
        assert_eq!(
            triplet_indices(4, 2, 1),
            vec![(0, 1, 1), (1, 2, 2), (2, 3, 3), (0, 1, 2), (1, 2, 3)]
        );
        assert_eq!(triplet_count(4, 2), 5);
        assert_eq!(triplet_count(1, 5), 0);
        assert!(triplet_indices(1, 5, 2).is_empty());
    }
}
