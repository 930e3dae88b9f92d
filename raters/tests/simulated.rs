//! The simulated rater through its public API: each noise model alone, the
//! statistics of the random ones (fixed seeds, bounds of 3 standard errors),
//! calibration, and reproducibility.

use mlrl_raters::bins::{class_of, quantile_edges};
use mlrl_raters::noise::{class_probabilities, segment_return};
use mlrl_raters::{Calibration, RaterConfig, SimulatedRater};

/// Rewards of `len` steps whose sum is exactly `ret`: ones, then the
/// fraction, then zeros.
fn segment(ret: f64, len: usize) -> Vec<f64> {
    assert!((0.0..=len as f64).contains(&ret));
    let whole = ret.floor() as usize;
    let mut r = vec![1.0; whole];
    if whole < len {
        r.push(ret - whole as f64);
        r.resize(len, 0.0);
    }
    assert_eq!(segment_return(&r), ret);
    r
}

fn rater(config: RaterConfig) -> SimulatedRater {
    SimulatedRater::new(config, 7, 0).unwrap()
}

/// |observed − p| ≤ 3 standard errors of a frequency over `n` draws.
fn assert_within_3se(count: usize, n: usize, p: f64, what: &str) {
    let observed = count as f64 / n as f64;
    let se = (p * (1.0 - p) / n as f64).sqrt();
    assert!(
        (observed - p).abs() <= 3.0 * se,
        "{what}: observed {observed}, expected {p} ± 3 × {se}"
    );
}

#[test]
fn the_deterministic_rater_bins_the_true_return_over_0_to_l() {
    let mut r = rater(RaterConfig::new(5));
    assert_eq!(r.fixed_edges(50), [0.0, 10.0, 20.0, 30.0, 40.0, 50.0]);
    assert_eq!(r.edges(50), r.fixed_edges(50));
    for (ret, class) in [
        (0.0, 0),
        (9.5, 0),
        (10.0, 1), // an edge: the bin above
        (25.0, 2),
        (39.75, 3),
        (40.0, 4),
        (50.0, 4),
    ] {
        assert_eq!(r.rate(&segment(ret, 50)), Some(class), "return {ret}");
    }
    // A segment of another length is binned over [0, its length].
    assert_eq!(r.fixed_edges(10), [0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
    assert_eq!(r.rate(&segment(7.0, 10)), Some(3));
}

#[test]
fn a_configured_range_clamps_returns_outside_it() {
    let mut r = rater(RaterConfig {
        range: Some([10.0, 30.0]),
        ..RaterConfig::new(4)
    });
    assert_eq!(r.fixed_edges(50), [10.0, 15.0, 20.0, 25.0, 30.0]);
    assert_eq!(r.rate(&segment(2.0, 50)), Some(0));
    assert_eq!(r.rate(&segment(17.0, 50)), Some(1));
    assert_eq!(r.rate(&segment(45.0, 50)), Some(3));
}

#[test]
fn stochastic_classes_follow_the_softmax_probabilities() {
    let config = RaterConfig {
        rationality: Some(0.3),
        ..RaterConfig::new(4)
    };
    let mut r = rater(config);
    let rewards = segment(18.5, 50);
    // Bins of 12.5: 18.5 is in bin 1, 6 from bin 0, 6.5 from bin 2, 19 from bin 3.
    let p = class_probabilities(18.5, &r.fixed_edges(50), 0.3);
    let z = 1.0 + (-1.8f64).exp() + (-1.95f64).exp() + (-5.7f64).exp();
    let hand = [
        (-1.8f64).exp() / z,
        1.0 / z,
        (-1.95f64).exp() / z,
        (-5.7f64).exp() / z,
    ];
    for (a, b) in p.iter().zip(hand) {
        assert!((a - b).abs() < 1e-12, "{p:?} vs {hand:?}");
    }
    let draws = 20_000;
    let mut counts = [0usize; 4];
    for _ in 0..draws {
        counts[r.rate(&rewards).unwrap() as usize] += 1;
    }
    for (i, &c) in counts.iter().enumerate() {
        assert_within_3se(c, draws, p[i], &format!("class {i}"));
    }
}

#[test]
fn mistakes_happen_at_rate_epsilon_and_only_to_neighbours() {
    let epsilon = 0.2;
    let config = RaterConfig {
        mistake: epsilon,
        ..RaterConfig::new(5)
    };
    let draws = 20_000;

    // An interior class (2): mistakes go to 1 or 3, half each.
    let mut r = rater(config.clone());
    let rewards = segment(25.0, 50);
    let (mut down, mut up) = (0, 0);
    for _ in 0..draws {
        match r.rate(&rewards).unwrap() {
            2 => {}
            1 => down += 1,
            3 => up += 1,
            c => panic!("class {c} is not a neighbour of 2"),
        }
    }
    assert_within_3se(down + up, draws, epsilon, "mistakes from class 2");
    assert_within_3se(down, down + up, 0.5, "mistakes down from class 2");

    // The top class (4): its only neighbour is 3.
    let mut r = SimulatedRater::new(config, 8, 0).unwrap();
    let rewards = segment(45.0, 50);
    let mut mistakes = 0;
    for _ in 0..draws {
        match r.rate(&rewards).unwrap() {
            4 => {}
            3 => mistakes += 1,
            c => panic!("class {c} is not a neighbour of 4"),
        }
    }
    assert_within_3se(mistakes, draws, epsilon, "mistakes from class 4");
}

#[test]
fn the_myopic_rater_discounts_towards_the_end_of_the_segment() {
    // L = 3, γ = 0.5: weights 0.25, 0.5, 1; range [0, 3] scaled to [0, 1.75].
    let myopic = RaterConfig {
        myopic_gamma: 0.5,
        ..RaterConfig::new(2)
    };
    let mut r = rater(myopic.clone());
    assert_eq!(r.fixed_edges(3), [0.0, 0.875, 1.75]);
    assert_eq!(r.rate(&[1.0, 1.0, 0.0]), Some(0)); // 0.75
    assert_eq!(r.rate(&[0.0, 1.0, 1.0]), Some(1)); // 1.5
    assert_eq!(r.rate(&[0.0, 0.0, 0.9]), Some(1)); // 0.9
    assert_eq!(r.rate(&[1.0, 1.0, 1.0]), Some(1)); // 1.75, the top
                                                   // Without discounting, the first two are alike (return 2 ≥ 1.5).
    let mut plain = rater(RaterConfig::new(2));
    assert_eq!(plain.rate(&[1.0, 1.0, 0.0]), Some(1));
    assert_eq!(plain.rate(&[0.0, 0.0, 0.9]), Some(0));
    // A configured range is scaled by the same Σγ^k / L = 1.75 / 3.
    let r = rater(RaterConfig {
        range: Some([0.0, 1.5]),
        ..myopic
    });
    let e = r.fixed_edges(3);
    assert_eq!(e[0], 0.0);
    assert!(
        (e[1] - 0.4375).abs() < 1e-15 && (e[2] - 0.875).abs() < 1e-15,
        "{e:?}"
    );
}

#[test]
fn segments_below_the_skip_threshold_get_no_rating() {
    let mut r = rater(RaterConfig {
        skip_below: Some(10.0),
        ..RaterConfig::new(5)
    });
    assert_eq!(r.rate(&segment(9.5, 50)), None);
    assert_eq!(r.rate(&segment(0.0, 50)), None);
    assert_eq!(r.rate(&segment(10.0, 50)), Some(1));
    // The threshold applies to the undiscounted return: 10 ones at the start
    // of the segment are worth almost nothing to a myopic rater, yet count.
    let mut r = rater(RaterConfig {
        skip_below: Some(10.0),
        myopic_gamma: 0.5,
        ..RaterConfig::new(5)
    });
    let mut early = vec![1.0; 10];
    early.resize(50, 0.0);
    assert_eq!(r.rate(&early), Some(0));
}

#[test]
fn skipping_and_noise_settings_do_not_shift_later_draws() {
    // Every call draws two uniforms, so the segments both raters rate meet the
    // same draws and, with the same noise, get the same classes.
    let noisy = RaterConfig {
        rationality: Some(0.2),
        mistake: 0.3,
        ..RaterConfig::new(5)
    };
    let mut all = rater(noisy.clone());
    let mut skipping = rater(RaterConfig {
        skip_below: Some(20.0),
        ..noisy
    });
    let returns: Vec<f64> = (0..300).map(|k| (k * 37 % 101) as f64 / 2.0).collect();
    let mut rated = 0;
    for &ret in &returns {
        let rewards = segment(ret, 50);
        let a = all.rate(&rewards);
        match skipping.rate(&rewards) {
            None => assert!(ret < 20.0),
            b => {
                assert_eq!(a, b, "return {ret}");
                rated += 1;
            }
        }
    }
    assert!(rated > 100, "{rated}");
}

#[test]
fn calibrated_edges_are_the_quantiles_of_recent_returns() {
    let mut r = rater(RaterConfig {
        calibration: Some(Calibration {
            history: 5,
            min_count: 3,
        }),
        ..RaterConfig::new(4)
    });
    // Fewer than min_count: the fixed range [0, 50] (bins of 12.5).
    assert_eq!(r.rate(&segment(2.0, 50)), Some(0));
    assert_eq!(r.rate(&segment(4.0, 50)), Some(0));
    assert_eq!(r.edges(50), r.fixed_edges(50));
    assert_eq!(r.rate(&segment(6.0, 50)), Some(0));
    // Now the quantiles of 2, 4, 6: positions 0, 0.5, 1, 1.5, 2.
    assert_eq!(r.edges(50), [2.0, 3.0, 4.0, 5.0, 6.0]);
    assert_eq!(r.rate(&segment(4.5, 50)), Some(2));
    assert_eq!(r.rate(&segment(1.0, 50)), Some(0));
    assert_eq!(r.history().collect::<Vec<_>>(), [2.0, 4.0, 6.0, 4.5, 1.0]);
    // The history keeps the last five.
    let later = [20.0, 9.0, 3.5, 14.25];
    for ret in later {
        let expected = class_of(ret, &r.edges(50));
        assert_eq!(r.rate(&segment(ret, 50)), Some(expected));
    }
    let kept = [1.0, 20.0, 9.0, 3.5, 14.25];
    assert_eq!(r.history().collect::<Vec<_>>(), kept);
    assert_eq!(r.edges(50), quantile_edges(&kept, 4));
    assert_eq!(r.edges(50), [1.0, 3.5, 9.0, 14.25, 20.0]);
}

#[test]
fn calibration_falls_back_to_the_fixed_range_while_all_returns_are_equal() {
    let mut r = rater(RaterConfig {
        calibration: Some(Calibration {
            history: 10,
            min_count: 2,
        }),
        ..RaterConfig::new(5)
    });
    for _ in 0..4 {
        assert_eq!(r.rate(&segment(30.0, 50)), Some(3));
    }
    assert_eq!(r.edges(50), r.fixed_edges(50));
}

#[test]
fn the_same_seed_gives_the_same_ratings_and_another_seed_others() {
    let config = RaterConfig {
        rationality: Some(0.5),
        mistake: 0.1,
        ..RaterConfig::new(6)
    };
    let ratings = |seed, id| {
        let mut r = SimulatedRater::new(config.clone(), seed, id).unwrap();
        (0..200)
            .map(|k| r.rate(&segment((k * 13 % 51) as f64, 50)).unwrap())
            .collect::<Vec<_>>()
    };
    assert_eq!(ratings(3, 0), ratings(3, 0));
    assert_ne!(ratings(3, 0), ratings(4, 0));
    assert_ne!(ratings(3, 0), ratings(3, 1));
}

#[test]
fn an_invalid_config_is_refused_with_the_field_named() {
    let e = SimulatedRater::new(
        RaterConfig {
            mistake: 2.0,
            ..RaterConfig::new(4)
        },
        0,
        0,
    )
    .unwrap_err();
    assert!(e.0.starts_with("rater.mistake = 2:"), "{e}");
}
