//! What the page tells a person about each task: a title and one plain
//! sentence on what a good clip looks like (from the task's reward in
//! dm_control, in words someone who has never seen RL understands).

/// The title and the "what good looks like" sentence of a task, or `None`
/// for a name that is not one of [`mlrl_shared::config::TASKS`].
pub fn describe(task: &str) -> Option<(&'static str, &'static str)> {
    Some(match task {
        "cartpole-balance" => (
            "Cart and pole",
            "Keep the pole upright and the cart near the middle.",
        ),
        "ball_in_cup-catch" => (
            "Ball in a cup",
            "Swing the ball into the cup and keep it there.",
        ),
        "finger-spin" => (
            "Spinning finger",
            "Flick the spinner with the finger so it keeps turning fast.",
        ),
        "cheetah-run" => ("Running cheetah", "Run forward as fast as possible."),
        "walker-walk" => (
            "Walking figure",
            "Stay upright, standing tall, and walk forward at a steady pace.",
        ),
        "quadruped-walk" => (
            "Four-legged walker",
            "Stay upright and walk forward at a steady pace.",
        ),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_task_is_described() {
        for task in mlrl_shared::config::TASKS {
            let (title, good) = super::describe(task).unwrap_or_else(|| panic!("{task}"));
            assert!(!title.is_empty() && good.ends_with('.'), "{task}");
        }
        assert_eq!(super::describe("walker-run"), None);
    }
}
