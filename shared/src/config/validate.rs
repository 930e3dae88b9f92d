//! [`Config::validate`]: every range, with errors that read
//! `section.field = value: expected ...`.

use super::{Config, TASKS};
use crate::name::{is_name, NAME_RULE};
use crate::{input_error, InputError};
use std::fmt::Display;
use std::ops::RangeInclusive;

pub(super) fn config(c: &Config) -> Result<(), InputError> {
    let (run, actors, ppo, eval, rating) = (&c.run, &c.actors, &c.ppo, &c.eval, &c.rating);
    let (reward, kl) = (&c.reward, &c.kl);
    let rollout = c.rollout_steps();
    let rollout_is = format!(
        "actors.processes × actors.envs_per_process × ppo.steps_per_env = {} × {} × {} = {rollout}",
        actors.processes, actors.envs_per_process, ppo.steps_per_env
    );

    // [run]
    if run.task.is_empty() {
        return Err(input_error!(
            "run.task is not set: expected one of {}",
            TASKS.join(", ")
        ));
    }
    let task_ok = TASKS.contains(&run.task.as_str());
    check("run.task", quoted(&run.task), task_ok, &tasks_expected())?;
    if let Some(name) = &run.name {
        check(
            "run.name",
            quoted(name),
            is_name(name),
            &format!("a name of {NAME_RULE} (it names the run's directory)"),
        )?;
    }

    // [actors]
    at_least_one("actors.processes", actors.processes)?;
    at_least_one("actors.envs_per_process", actors.envs_per_process)?;

    // [ppo]
    at_least_one("ppo.steps_per_env", ppo.steps_per_env)?;
    check(
        "run.total_steps",
        run.total_steps,
        run.total_steps as u128 >= rollout,
        &format!("at least one rollout, {rollout_is} steps"),
    )?;
    at_least_one("ppo.epochs", ppo.epochs)?;
    check(
        "ppo.minibatch",
        ppo.minibatch,
        ppo.minibatch >= 1 && ppo.minibatch as u128 <= rollout,
        &format!("an integer from 1 to the rollout's size, {rollout_is}"),
    )?;
    unit_half_open("ppo.gamma", ppo.gamma)?;
    unit_half_open("ppo.gae_lambda", ppo.gae_lambda)?;
    check(
        "ppo.clip_range",
        ppo.clip_range,
        ppo.clip_range > 0.0 && ppo.clip_range < 1.0,
        "a number in (0, 1)",
    )?;
    positive("ppo.learning_rate", ppo.learning_rate)?;
    check(
        "ppo.entropy_coef",
        ppo.entropy_coef,
        ppo.entropy_coef.is_finite() && ppo.entropy_coef >= 0.0,
        "a finite number ≥ 0",
    )?;
    positive("ppo.value_coef", ppo.value_coef)?;
    positive("ppo.max_grad_norm", ppo.max_grad_norm)?;
    hidden("ppo.policy_hidden", &ppo.policy_hidden)?;
    hidden("ppo.value_hidden", &ppo.value_hidden)?;
    check(
        "ppo.log_std_init",
        ppo.log_std_init,
        ppo.log_std_init.is_finite(),
        "a finite number",
    )?;
    at_least_one("ppo.gsde_sample_freq", ppo.gsde_sample_freq)?;

    // [eval]
    check(
        "eval.every_steps",
        eval.every_steps,
        eval.every_steps >= 1,
        "an integer ≥ 1",
    )?;
    at_least_one("eval.episodes", eval.episodes)?;

    // [rating]
    check_classes("rating.classes", rating.classes)?;
    check(
        "rating.segment_steps",
        rating.segment_steps,
        (1..=1000).contains(&rating.segment_steps),
        "an integer from 1 to 1000 (a DMC episode's length)",
    )?;
    at_least_one("rating.budget", rating.budget)?;
    check(
        "rating.round_size",
        rating.round_size,
        rating.round_size >= 1 && rating.round_size <= rating.budget,
        &format!("an integer from 1 to rating.budget = {}", rating.budget),
    )?;
    check(
        "rating.round_every_steps",
        rating.round_every_steps,
        rating.round_every_steps >= 1,
        "an integer ≥ 1",
    )?;
    check_ratings_per_segment("rating.ratings_per_segment", rating.ratings_per_segment)?;
    if let Some(labels) = &rating.labels {
        check_labels(
            ("rating.labels", labels),
            ("rating.classes", rating.classes),
        )?;
    }

    // [learner]
    check(
        "learner.threads",
        c.learner.threads,
        c.learner.threads <= 1024,
        "an integer from 0 (libtorch's choice) to 1024",
    )?;
    if c.learner.update == super::UpdateKernel::Faer {
        check(
            "learner.update",
            "\"faer\"",
            c.learner.cpu_kernels == super::CpuKernels::Native,
            "\"auto\" or \"libtorch\" with learner.cpu_kernels = \"avx2\" (faer picks \
             AVX-512 where the CPU has it, so only libtorch's update can be pinned to AVX2)",
        )?;
        check(
            "learner.update",
            "\"faer\"",
            c.learner.device != super::Device::Cuda,
            "\"auto\" or \"libtorch\" with learner.device = \"cuda\" (faer's update runs on the CPU)",
        )?;
    }

    // [reward]
    at_least_one("reward.ensemble", reward.ensemble)?;
    hidden("reward.hidden", &reward.hidden)?;
    positive("reward.learning_rate", reward.learning_rate)?;
    check(
        "reward.batch",
        reward.batch,
        reward.batch >= 2,
        "an integer ≥ 2 (the likelihood's bounds need two segments)",
    )?;
    at_least_one("reward.max_epochs", reward.max_epochs)?;
    at_least_one("reward.min_epochs", reward.min_epochs)?;
    check(
        "reward.min_epochs",
        reward.min_epochs,
        reward.min_epochs <= reward.max_epochs,
        &format!("at most reward.max_epochs = {}", reward.max_epochs),
    )?;
    unit_half_open("reward.stop_accuracy", reward.stop_accuracy)?;
    positive("reward.sharpness", reward.sharpness)?;
    at_least_one("reward.candidates_factor", reward.candidates_factor)?;
    at_least_one("reward.pretrain_knn", reward.pretrain_knn)?;

    // [kl]
    if let Some(w) = &kl.weights {
        let want = rating.classes as usize - 1;
        check(
            "kl.weights",
            format!("{w:?}"),
            w.len() == want,
            &format!(
                "one weight per non-top class: rating.classes − 1 = {want} numbers, lowest class first"
            ),
        )?;
        for (i, &x) in w.iter().enumerate() {
            check(
                &format!("kl.weights[{i}]"),
                x,
                x.is_finite() && x >= 0.0,
                "a finite number ≥ 0",
            )?;
        }
    }
    check(
        "kl.coef",
        kl.coef,
        kl.coef.is_finite() && kl.coef >= 0.0,
        "a finite number ≥ 0",
    )?;
    positive("kl.target", kl.target)?;
    positive("kl.ridge", kl.ridge)?;

    // [simulated_rater]
    c.simulated_rater.validate_for_run(rating.classes)?;
    Ok(())
}

/// `field = value: expected what` unless `ok`: the one form of every
/// validation error (the raters' config uses it too).
pub fn check(field: &str, value: impl Display, ok: bool, expected: &str) -> Result<(), InputError> {
    if ok {
        Ok(())
    } else {
        Err(input_error!("{field} = {value}: expected {expected}"))
    }
}

/// How many rating classes a segment may have: the one limit of the run's
/// `rating.classes`, the raters' `--classes` and the ratings store.
pub const CLASSES: RangeInclusive<u32> = 2..=10;
/// How many ratings one segment may ask for: `rating.ratings_per_segment`,
/// `--ratings-per-segment` and the store.
pub const RATINGS_PER_SEGMENT: RangeInclusive<u32> = 1..=100;
/// The longest class label, in characters.
pub const MAX_LABEL_CHARS: usize = 40;

/// `classes` in [`CLASSES`]; `field` names it in the error.
pub fn check_classes(field: &str, classes: u32) -> Result<(), InputError> {
    check(
        field,
        classes,
        CLASSES.contains(&classes),
        &integer_in(&CLASSES),
    )
}

/// `n` in [`RATINGS_PER_SEGMENT`]; `field` names it in the error.
pub fn check_ratings_per_segment(field: &str, n: u32) -> Result<(), InputError> {
    check(
        field,
        n,
        RATINGS_PER_SEGMENT.contains(&n),
        &integer_in(&RATINGS_PER_SEGMENT),
    )
}

/// One label per class, each with something besides spaces and at most
/// [`MAX_LABEL_CHARS`] characters; each pair is a field's name and value.
pub fn check_labels(
    (field, labels): (&str, &[String]),
    (classes_field, classes): (&str, u32),
) -> Result<(), InputError> {
    check(
        field,
        format!("{labels:?}"),
        labels.len() == classes as usize,
        &format!("one label per class, {classes_field} = {classes}"),
    )?;
    for (i, label) in labels.iter().enumerate() {
        check(
            &format!("{field}[{i}]"),
            quoted(label),
            !label.trim().is_empty() && label.chars().count() <= MAX_LABEL_CHARS,
            &format!("a non-empty label of at most {MAX_LABEL_CHARS} characters"),
        )?;
    }
    Ok(())
}

fn integer_in(range: &RangeInclusive<u32>) -> String {
    format!("an integer from {} to {}", range.start(), range.end())
}

fn at_least_one(field: &str, value: usize) -> Result<(), InputError> {
    check(field, value, value >= 1, "an integer ≥ 1")
}

/// In (0, 1] (NaN fails).
fn unit_half_open(field: &str, value: f64) -> Result<(), InputError> {
    check(
        field,
        value,
        value > 0.0 && value <= 1.0,
        "a number in (0, 1]",
    )
}

/// Finite and > 0 (NaN fails).
fn positive(field: &str, value: f64) -> Result<(), InputError> {
    check(
        field,
        value,
        value.is_finite() && value > 0.0,
        "a finite number > 0",
    )
}

fn hidden(field: &str, sizes: &[usize]) -> Result<(), InputError> {
    check(
        field,
        format!("{sizes:?}"),
        !sizes.is_empty() && sizes.iter().all(|&n| n >= 1),
        "a non-empty list of layer sizes, each ≥ 1",
    )
}

fn quoted(s: &str) -> String {
    format!("{s:?}")
}

fn tasks_expected() -> String {
    format!("one of {}", TASKS.join(", "))
}
