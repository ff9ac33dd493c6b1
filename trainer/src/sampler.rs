//! Which frames a batch holds — pure index arithmetic, no tensors, so every rule is tested
//! directly: windows of random length padded to the maximum (the reference's `PlayDataset`),
//! goals relabeled in hindsight with a geometric offset in window strides or a kNN hard
//! negative (TACO-RL), and one-step transitions with goals for CQL+HER.

use crate::rng::Rng;

/// Episodes as contiguous frame ranges of the cache.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Spans {
    /// `(first frame, frames)` per episode, in cache order.
    pub spans: Vec<(usize, usize)>,
}

impl Spans {
    /// The episode holding frame `frame` and its inclusive last frame.
    pub fn episode_end(&self, frame: usize) -> usize {
        let i = self
            .spans
            .partition_point(|&(s, _)| s <= frame)
            .saturating_sub(1);
        let (s, n) = self.spans[i];
        s + n - 1
    }

    /// Every window start for windows of `max_window` frames (an episode shorter than that
    /// contributes none): `start ∈ [s, s + n − max_window]`.
    pub fn window_starts(&self, episodes: &[usize], max_window: usize) -> Vec<usize> {
        let mut out = Vec::new();
        for &e in episodes {
            let (s, n) = self.spans[e];
            if n >= max_window {
                out.extend(s..=s + n - max_window);
            }
        }
        out
    }

    /// Every frame of `episodes`, in cache order.
    pub fn frames(&self, episodes: &[usize]) -> Vec<usize> {
        let mut out = Vec::new();
        for &e in episodes {
            let (s, n) = self.spans[e];
            out.extend(s..s + n);
        }
        out
    }

    /// Every frame that has a successor in its episode (one-step transitions).
    pub fn transition_starts(&self, episodes: &[usize]) -> Vec<usize> {
        let mut out = Vec::new();
        for &e in episodes {
            let (s, n) = self.spans[e];
            if n >= 2 {
                out.extend(s..s + n - 1);
            }
        }
        out
    }
}

/// One window: `frames[j]` for `j < max_window`, the last real frame repeated after `len`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Window {
    pub start: usize,
    pub len: usize,
    pub frames: Vec<usize>,
}

impl Window {
    pub fn new(start: usize, len: usize, max_window: usize) -> Self {
        let frames = (0..max_window).map(|j| start + j.min(len - 1)).collect();
        Self { start, len, frames }
    }

    /// Whether step `j` is padding (its continuous relative action is zeroed; the gripper
    /// repeats the last real one).
    pub fn is_padding(&self, j: usize) -> bool {
        j >= self.len
    }

    pub fn last(&self) -> usize {
        self.start + self.len - 1
    }
}

/// A relabeled goal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Goal {
    pub frame: usize,
    /// The geometric offset in strides; `None` for a kNN negative (or its random fallback).
    pub offset: Option<usize>,
    /// 1 when the goal is exactly the window's last frame (offset 1), else 0; `done` = reward.
    pub reward: f32,
}

/// Goal relabeling rules (TACO-RL: stride = window length − 1; CQL+HER: stride 1).
#[derive(Debug, Clone)]
pub struct GoalSampler {
    pub geometric_p: f64,
    pub knn_prob: f64,
}

impl GoalSampler {
    /// A goal for a segment that starts at `start` and ends at `last` (`stride` = last −
    /// start): with `knn_prob` one of `neighbours` (the caller's key frame's list; −1 marks
    /// no neighbour), or a random frame of `fallback` (the sampling split's own frames, so
    /// that training never sees a validation frame) when the list is empty; else `start +
    /// stride·k`, `k ~ Geom(p)`, clipped to the episode's end. Reward 1 iff the goal frame is
    /// `last` by offset 1.
    pub fn sample(
        &self,
        rng: &mut Rng,
        spans: &Spans,
        start: usize,
        last: usize,
        neighbours: &[i64],
        fallback: &[usize],
    ) -> Goal {
        if rng.chance(self.knn_prob) {
            let valid: Vec<usize> = neighbours
                .iter()
                .filter_map(|&n| usize::try_from(n).ok())
                .collect();
            let frame = if valid.is_empty() {
                fallback[rng.below(fallback.len())]
            } else {
                valid[rng.below(valid.len())]
            };
            return Goal {
                frame,
                offset: None,
                reward: 0.0,
            };
        }
        let k = rng.geometric(self.geometric_p);
        let stride = last - start;
        let frame = start
            .saturating_add(stride.saturating_mul(k))
            .min(spans.episode_end(start));
        Goal {
            frame,
            offset: Some(k),
            reward: if k == 1 { 1.0 } else { 0.0 },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spans() -> Spans {
        Spans {
            spans: vec![(0, 20), (20, 10), (30, 40)],
        }
    }

    #[test]
    fn windows_fit_their_episode_and_pad_by_repetition() {
        let s = spans();
        let starts = s.window_starts(&[0, 1, 2], 16);
        // Episode 0: 0..=4; episode 1 (10 frames) none; episode 2: 30..=54.
        assert_eq!(starts.len(), 5 + 25);
        assert!(starts.iter().all(|&st| s.episode_end(st) >= st + 15));
        let w = Window::new(3, 9, 16);
        assert_eq!(&w.frames[..9], &[3, 4, 5, 6, 7, 8, 9, 10, 11]);
        assert!(w.frames[9..].iter().all(|&f| f == 11));
        assert!(!w.is_padding(8) && w.is_padding(9));
        assert_eq!(w.last(), 11);
        assert_eq!(s.transition_starts(&[1]), (20..29).collect::<Vec<_>>());
    }

    #[test]
    fn geometric_goals_in_window_strides_with_rewards() {
        let s = spans();
        let g = GoalSampler {
            geometric_p: 0.3,
            knn_prob: 0.0,
        };
        let mut rng = Rng::new(5);
        let all = s.frames(&[0, 1, 2]);
        let (mut positives, n) = (0, 20_000);
        for _ in 0..n {
            // Window 30..=40 (length 11, stride 10) in episode 2 (ends at 69).
            let goal = g.sample(&mut rng, &s, 30, 40, &[], &all);
            let k = goal.offset.unwrap_or(0);
            assert!(k >= 1);
            assert_eq!(goal.frame, (30 + 10 * k).min(69));
            assert_eq!(goal.reward, if k == 1 { 1.0 } else { 0.0 });
            if goal.reward == 1.0 {
                assert_eq!(goal.frame, 40);
                positives += 1;
            }
        }
        let f = positives as f64 / n as f64;
        assert!((f - 0.3).abs() < 0.015, "positives {f}");
    }

    #[test]
    fn knn_goals_are_negatives_from_the_list() {
        let s = spans();
        let g = GoalSampler {
            geometric_p: 0.3,
            knn_prob: 1.0,
        };
        let mut rng = Rng::new(6);
        let train = s.frames(&[0, 2]);
        for _ in 0..100 {
            let goal = g.sample(&mut rng, &s, 0, 10, &[50, 60, -1], &train);
            assert!(goal.frame == 50 || goal.frame == 60);
            assert_eq!((goal.reward, goal.offset), (0.0, None));
        }
        // No neighbour: a random frame of the sampling split (episodes 0 and 2 here, never
        // episode 1's 20..30), still a negative.
        let mut seen = std::collections::BTreeSet::new();
        for _ in 0..2000 {
            let goal = g.sample(&mut rng, &s, 0, 10, &[-1, -1], &train);
            assert!(
                !(20..30).contains(&goal.frame),
                "fallback {} is not in the split",
                goal.frame
            );
            assert_eq!((goal.reward, goal.offset), (0.0, None));
            seen.insert(goal.frame);
        }
        assert_eq!(
            seen.len(),
            train.len(),
            "every frame of the split can be drawn"
        );
        // The overall mix at the paper's settings: 0.9·0.3 = 27 % positives.
        let g = GoalSampler {
            geometric_p: 0.3,
            knn_prob: 0.1,
        };
        let n = 20_000;
        let pos = (0..n)
            .filter(|_| g.sample(&mut rng, &s, 30, 40, &[5], &train).reward == 1.0)
            .count();
        assert!((pos as f64 / n as f64 - 0.27).abs() < 0.015);
    }
}
