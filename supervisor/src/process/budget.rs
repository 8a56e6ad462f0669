//! The restart budget: how often and after how long a service is started again.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::config::{RestartPolicy, ServiceConfig};

/// The restart decision after a process ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Decision {
    /// Start it again after the backoff.
    Restart {
        /// The backoff.
        after: Duration,
        /// Restarts within the window, this one included.
        in_window: u32,
    },
    /// Leave it ended (a clean exit under `on-failure`, or a requested stop).
    Stay,
    /// The budget is used up, or the policy says never.
    GiveUp(String),
}

/// A service's restart budget: at most `max_restarts` within a sliding window, with a backoff
/// that doubles with every restart in the window.
#[derive(Debug, Clone)]
pub struct RestartBudget {
    policy: RestartPolicy,
    max_restarts: u32,
    window: Duration,
    initial: Duration,
    longest: Duration,
    recent: VecDeque<Instant>,
}

impl RestartBudget {
    /// The budget of a service's settings.
    pub fn new(settings: &ServiceConfig) -> Self {
        Self {
            policy: settings.restart,
            max_restarts: settings.max_restarts,
            window: settings.restart_window(),
            initial: Duration::from_millis(settings.backoff_initial_ms),
            longest: Duration::from_millis(settings.backoff_max_ms),
            recent: VecDeque::new(),
        }
    }

    /// What to do when the process ended at `now`, `failed` or cleanly.
    pub fn decide(&mut self, now: Instant, failed: bool) -> Decision {
        match (self.policy, failed) {
            (RestartPolicy::Never, true) => {
                return Decision::GiveUp("it failed and its restart policy is never".to_owned());
            }
            (RestartPolicy::Never | RestartPolicy::OnFailure, false) => return Decision::Stay,
            _ => {}
        }
        while self.recent.front().is_some_and(|t| now.duration_since(*t) > self.window) {
            self.recent.pop_front();
        }
        if self.recent.len() >= self.max_restarts as usize {
            return Decision::GiveUp(format!(
                "its restart budget is used up: {} restarts within {:.0} s",
                self.recent.len(),
                self.window.as_secs_f64()
            ));
        }
        self.recent.push_back(now);
        let n = self.recent.len() as u32;
        let after = self.initial.saturating_mul(1 << (n - 1).min(20)).min(self.longest);
        Decision::Restart { after, in_window: n }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(policy: RestartPolicy, max: u32) -> ServiceConfig {
        ServiceConfig {
            restart: policy,
            max_restarts: max,
            restart_window_s: 10.0,
            backoff_initial_ms: 100,
            backoff_max_ms: 1_000,
            ..ServiceConfig::builtin("planner")
        }
    }

    #[test]
    fn the_backoff_doubles_up_to_its_cap_and_the_budget_runs_out_in_the_window() {
        let mut budget = RestartBudget::new(&settings(RestartPolicy::OnFailure, 5));
        let t0 = Instant::now();
        let waits: Vec<_> = (0..5)
            .map(|k| match budget.decide(t0 + Duration::from_secs(k), true) {
                Decision::Restart { after, .. } => after.as_millis(),
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(waits, [100, 200, 400, 800, 1000]);
        let Decision::GiveUp(why) = budget.decide(t0 + Duration::from_secs(5), true) else {
            panic!("the sixth restart within 10 s must give up");
        };
        assert!(why.contains("5 restarts within 10 s"), "{why}");
        // Restarts older than the window no longer count: the budget is back.
        assert_eq!(
            budget.decide(t0 + Duration::from_secs(13), true),
            Decision::Restart { after: Duration::from_millis(400), in_window: 3 }
        );
    }

    #[test]
    fn the_policies_decide_clean_exits_and_failures() {
        let now = Instant::now();
        let mut never = RestartBudget::new(&settings(RestartPolicy::Never, 5));
        assert_eq!(never.decide(now, false), Decision::Stay);
        assert!(matches!(never.decide(now, true), Decision::GiveUp(_)));
        let mut on_failure = RestartBudget::new(&settings(RestartPolicy::OnFailure, 5));
        assert_eq!(on_failure.decide(now, false), Decision::Stay);
        assert!(matches!(on_failure.decide(now, true), Decision::Restart { .. }));
        let mut always = RestartBudget::new(&settings(RestartPolicy::Always, 5));
        assert!(matches!(always.decide(now, false), Decision::Restart { .. }));
    }
}
