//! Segments as f32 rows for the reward model: unrated candidates
//! ([`SegmentRows`]) and the append-only store of rated ones ([`RatedSet`]).
//!
//! A segment is `steps` consecutive (observation, action) rows of one
//! environment; segments are stored back to back, row-major, so segment i's
//! observations are `obs[i·steps·O .. (i+1)·steps·O]`.

/// Segments of a fixed length and width, back to back.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SegmentRows {
    obs_dim: usize,
    act_dim: usize,
    steps: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
}

impl SegmentRows {
    /// No segments yet, each to be `steps` rows of `obs_dim` + `act_dim`.
    pub fn new(obs_dim: usize, act_dim: usize, steps: usize) -> SegmentRows {
        assert!(
            obs_dim + act_dim > 0 && steps > 0,
            "segments need rows and columns"
        );
        SegmentRows {
            obs_dim,
            act_dim,
            steps,
            obs: Vec::new(),
            actions: Vec::new(),
        }
    }

    /// Appends one segment: `steps × obs_dim` observations and
    /// `steps × act_dim` actions, row-major.
    pub fn push(&mut self, obs: &[f32], actions: &[f32]) -> Result<(), String> {
        self.check(obs.len(), actions.len())?;
        if let Some(j) = obs.iter().chain(actions).position(|v| !v.is_finite()) {
            return Err(format!("segment value {j} is not finite"));
        }
        self.obs.extend_from_slice(obs);
        self.actions.extend_from_slice(actions);
        Ok(())
    }

    /// [`SegmentRows::push`] from f64 rows (a [`crate::segments::Segment`]'s).
    pub fn push_f64(&mut self, obs: &[f64], actions: &[f64]) -> Result<(), String> {
        let o: Vec<f32> = obs.iter().map(|&v| v as f32).collect();
        let a: Vec<f32> = actions.iter().map(|&v| v as f32).collect();
        self.push(&o, &a)
    }

    fn check(&self, obs: usize, actions: usize) -> Result<(), String> {
        let (o, a) = (self.steps * self.obs_dim, self.steps * self.act_dim);
        if obs != o || actions != a {
            return Err(format!(
                "segment of {obs} observation and {actions} action values, expected {o} and {a} \
                 ({} steps of {} + {})",
                self.steps, self.obs_dim, self.act_dim
            ));
        }
        Ok(())
    }

    /// Number of segments.
    pub fn len(&self) -> usize {
        self.obs
            .len()
            .checked_div(self.steps * self.obs_dim)
            .unwrap_or_else(|| self.actions.len() / (self.steps * self.act_dim))
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    pub fn steps(&self) -> usize {
        self.steps
    }
    /// All observation rows, `len · steps × obs_dim`.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }
    /// All action rows, `len · steps × act_dim`.
    pub fn actions(&self) -> &[f32] {
        &self.actions
    }
    /// Segment i's observation rows.
    pub fn segment_obs(&self, i: usize) -> &[f32] {
        let w = self.steps * self.obs_dim;
        &self.obs[i * w..(i + 1) * w]
    }
    /// Segment i's action rows.
    pub fn segment_actions(&self, i: usize) -> &[f32] {
        let w = self.steps * self.act_dim;
        &self.actions[i * w..(i + 1) * w]
    }
}

/// Every rated segment so far, with its class; append-only.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RatedSet {
    rows: SegmentRows,
    classes: Vec<u32>,
    counts: Vec<usize>,
}

impl RatedSet {
    /// Empty, for `n_classes` rating classes.
    pub fn new(obs_dim: usize, act_dim: usize, steps: usize, n_classes: usize) -> RatedSet {
        assert!(n_classes > 0, "at least one rating class");
        RatedSet {
            rows: SegmentRows::new(obs_dim, act_dim, steps),
            classes: Vec::new(),
            counts: vec![0; n_classes],
        }
    }

    /// Appends a rated segment (see [`SegmentRows::push`]); `class` in 0..n.
    pub fn push(&mut self, obs: &[f32], actions: &[f32], class: u32) -> Result<(), String> {
        let n = self.counts.len();
        if class as usize >= n {
            return Err(format!("rating class {class}, expected 0..{n}"));
        }
        self.rows.push(obs, actions)?;
        self.classes.push(class);
        self.counts[class as usize] += 1;
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.classes.len()
    }
    pub fn is_empty(&self) -> bool {
        self.classes.is_empty()
    }
    /// Number of rating classes n.
    pub fn n_classes(&self) -> usize {
        self.counts.len()
    }
    /// Segments per class, lowest first.
    pub fn class_counts(&self) -> &[usize] {
        &self.counts
    }
    /// The class of each segment, in push order.
    pub fn classes(&self) -> &[u32] {
        &self.classes
    }
    /// The segments, in push order.
    pub fn rows(&self) -> &SegmentRows {
        &self.rows
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rated_set_appends_counts_and_refuses_bad_segments() {
        let mut set = RatedSet::new(2, 1, 3, 4);
        set.push(&[0.0; 6], &[1.0; 3], 2).unwrap();
        set.push(&[1.0; 6], &[2.0; 3], 0).unwrap();
        set.push(&[2.0; 6], &[3.0; 3], 2).unwrap();
        assert_eq!((set.len(), set.class_counts()), (3, &[1, 0, 2, 0][..]));
        assert_eq!(set.classes(), [2, 0, 2]);
        assert_eq!(set.rows().segment_obs(1), [1.0; 6]);
        assert_eq!(set.rows().segment_actions(2), [3.0; 3]);
        assert!(set
            .push(&[0.0; 6], &[0.0; 3], 4)
            .unwrap_err()
            .contains("class 4"));
        assert!(set
            .push(&[0.0; 5], &[0.0; 3], 1)
            .unwrap_err()
            .contains("expected 6"));
        assert!(set.push(&[f32::NAN; 6], &[0.0; 3], 1).is_err());
        assert_eq!(set.len(), 3);
        let mut rows = SegmentRows::new(0, 2, 2);
        rows.push_f64(&[], &[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(rows.len(), 1);
    }
}
