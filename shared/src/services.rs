//! iceoryx2 service names, in one place so that the daemon and every client agree.
//!
//! All names live under a prefix so that several cells (or test runs) can share one machine:
//! `insertion/<instance>/...`, where `<instance>` defaults to [`DEFAULT_INSTANCE`] and is set by
//! the `instance` key of the controller and learner configs.

/// Instance name used when a config does not set one.
pub const DEFAULT_INSTANCE: &str = "cell0";

/// Names of every iceoryx2 service of one controller instance.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// publish-subscribe [`crate::messages::ControllerState`], 500 Hz, latest value.
    pub state: String,
    /// publish-subscribe [`crate::messages::Observation`], 20 Hz.
    pub observation: String,
    /// event: notified after each observation is published, so a learner can wait without
    /// spinning.
    pub observation_event: String,
    /// publish-subscribe [`crate::messages::Action`], 20 Hz, learner to controller.
    pub action: String,
    /// event: notified after each action is published (wakes the lockstep loop).
    pub action_event: String,
    /// request-response [`crate::messages::CommandRequest`] -> [`crate::messages::CommandResponse`].
    pub command: String,
}

impl ServiceNames {
    pub fn for_instance(instance: &str) -> Self {
        let base = format!("insertion/{instance}");
        Self {
            state: format!("{base}/state"),
            observation: format!("{base}/observation"),
            observation_event: format!("{base}/observation/event"),
            action: format!("{base}/action"),
            action_event: format!("{base}/action/event"),
            command: format!("{base}/command"),
        }
    }
}

impl Default for ServiceNames {
    fn default() -> Self {
        Self::for_instance(DEFAULT_INSTANCE)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_distinct_and_prefixed() {
        let n = ServiceNames::for_instance("test42");
        let all = [
            &n.state,
            &n.observation,
            &n.observation_event,
            &n.action,
            &n.action_event,
            &n.command,
        ];
        for (i, a) in all.iter().enumerate() {
            assert!(a.starts_with("insertion/test42/"), "{a}");
            for b in &all[i + 1..] {
                assert_ne!(a, b);
            }
        }
    }
}
