//! Training metrics as the paper reports them.

/// One finished training episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeRecord {
    /// Training step (cumulative environment steps) at the end of the episode.
    pub end_step: u64,
    pub success: bool,
    pub collision: bool,
}

/// Window of episodes over which the success rate is taken (DESIGN.md).
pub const CONVERGENCE_WINDOW: usize = 20;
/// Success rate over the window that counts as converged.
pub const CONVERGENCE_RATE: f64 = 0.9;

/// Steps to converge: the first training step at which the success rate over the last
/// [`CONVERGENCE_WINDOW`] episodes reaches [`CONVERGENCE_RATE`]; `None` if it never does.
pub fn steps_to_converge(episodes: &[EpisodeRecord]) -> Option<u64> {
    if episodes.len() < CONVERGENCE_WINDOW {
        return None;
    }
    let needed = (CONVERGENCE_RATE * CONVERGENCE_WINDOW as f64).ceil() as usize;
    let mut successes = episodes[..CONVERGENCE_WINDOW]
        .iter()
        .filter(|e| e.success)
        .count();
    if successes >= needed {
        return Some(episodes[CONVERGENCE_WINDOW - 1].end_step);
    }
    for i in CONVERGENCE_WINDOW..episodes.len() {
        successes += usize::from(episodes[i].success);
        successes -= usize::from(episodes[i - CONVERGENCE_WINDOW].success);
        if successes >= needed {
            return Some(episodes[i].end_step);
        }
    }
    None
}

/// P_col of section 5.2.3: collisions / episodes x 100 %.
pub fn collision_percentage(episodes: &[EpisodeRecord]) -> f64 {
    if episodes.is_empty() {
        return 0.0;
    }
    100.0 * episodes.iter().filter(|e| e.collision).count() as f64 / episodes.len() as f64
}

/// Success rate over the last `window` episodes (all if fewer).
pub fn recent_success_rate(episodes: &[EpisodeRecord], window: usize) -> f64 {
    let tail = &episodes[episodes.len().saturating_sub(window)..];
    if tail.is_empty() {
        return 0.0;
    }
    tail.iter().filter(|e| e.success).count() as f64 / tail.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(pattern: &[bool]) -> Vec<EpisodeRecord> {
        pattern
            .iter()
            .enumerate()
            .map(|(i, &success)| EpisodeRecord {
                end_step: 100 * (i as u64 + 1),
                success,
                collision: !success && i % 2 == 0,
            })
            .collect()
    }

    #[test]
    fn converges_at_the_first_window_with_18_of_20() {
        let mut p = vec![false; 10];
        p.extend(vec![true; 17]);
        assert_eq!(
            steps_to_converge(&run(&p)),
            None,
            "17 successes are not enough"
        );
        p.push(true);
        // Window ending at episode 28 holds 18 successes -> converged at its end step.
        assert_eq!(steps_to_converge(&run(&p)), Some(2800));
    }

    #[test]
    fn never_converges_or_too_few_episodes() {
        assert_eq!(steps_to_converge(&run(&[true; 19])), None);
        let alternating: Vec<bool> = (0..100).map(|i| i % 2 == 0).collect();
        assert_eq!(steps_to_converge(&run(&alternating)), None);
        assert_eq!(steps_to_converge(&run(&[true; 20])), Some(2000));
    }

    #[test]
    fn collision_percentage_counts_collisions() {
        let r = run(&[false, false, false, true]);
        assert_eq!(collision_percentage(&r), 50.0);
        assert_eq!(collision_percentage(&[]), 0.0);
        assert_eq!(recent_success_rate(&r, 2), 0.5);
    }
}
