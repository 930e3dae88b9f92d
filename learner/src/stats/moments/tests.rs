//! Tests of [`super::Moments`]: the three ways in agree, bad input changes
//! nothing, saved moments are checked on loading.

use super::*;
use crate::stats::testdata;

/// Means agree to `tol` relative to the spread; co-moments to `tol`
/// relative to `√(M2_ii M2_jj)` (so near-zero off-diagonals are judged fairly).
fn assert_agree(a: &Moments, b: &Moments, tol: f64) {
    assert_eq!(a.count(), b.count());
    let k = a.dim();
    for i in 0..k {
        let spread = (b.m2()[i * k + i] / b.count() as f64).sqrt();
        let (x, y) = (a.mean()[i], b.mean()[i]);
        assert!(
            (x - y).abs() <= tol * (y.abs() + spread),
            "mean {i}: {x} vs {y}"
        );
        for j in 0..k {
            let scale = (b.m2()[i * k + i] * b.m2()[j * k + j]).sqrt();
            let (x, y) = (a.m2()[i * k + j], b.m2()[i * k + j]);
            assert!((x - y).abs() <= tol * scale, "m2 ({i},{j}): {x} vs {y}");
        }
    }
}

#[test]
fn a_hand_example() {
    let m = Moments::from_rows(&[1.0, 2.0, 3.0, 6.0, 5.0, 4.0], 2).unwrap();
    assert_eq!(m.mean(), &[3.0, 4.0]);
    // Centred rows (−2, −2), (0, 2), (2, 0).
    assert_eq!(m.m2(), &[8.0, 4.0, 4.0, 8.0]);
    assert_eq!(m.covariance(1).unwrap(), vec![4.0, 2.0, 2.0, 4.0]);
    let mut w = Moments::new(2);
    for row in [[1.0, 2.0], [3.0, 6.0], [5.0, 4.0]] {
        w.push(&row).unwrap();
    }
    assert_eq!(w, m);
}

#[test]
fn pushes_merges_of_any_split_and_the_batch_agree() {
    let (n, k) = (1000, 6);
    let mut r = testdata::gen(11);
    let rows = testdata::rows(&mut r, n, k, 0.7);
    let reference = Moments::from_rows(&rows, k).unwrap();

    let mut pushed = Moments::new(k);
    for row in rows.chunks_exact(k) {
        pushed.push(row).unwrap();
    }
    assert_agree(&pushed, &reference, 1e-12);

    // Arbitrary splits, merged left to right and as a balanced tree.
    for cuts in [
        vec![1, 2, 500, 999],
        vec![128, 256, 384, 512, 640, 768, 896],
        vec![0, 1000],
    ] {
        let mut bounds = vec![0];
        bounds.extend(&cuts);
        bounds.push(n);
        let parts: Vec<Moments> = bounds
            .windows(2)
            .map(|w| Moments::from_rows(&rows[w[0] * k..w[1] * k], k).unwrap())
            .collect();
        let mut linear = Moments::new(k);
        for p in &parts {
            linear.merge(p).unwrap();
        }
        assert_agree(&linear, &reference, 1e-12);
        let mut level = parts;
        while level.len() > 1 {
            level = level
                .chunks(2)
                .map(|pair| {
                    let mut m = pair[0].clone();
                    if let Some(b) = pair.get(1) {
                        m.merge(b).unwrap();
                    }
                    m
                })
                .collect();
        }
        assert_agree(&level[0], &reference, 1e-12);
    }

    let mut batched = Moments::new(k);
    for chunk in rows.chunks(128 * k) {
        batched.push_batch(chunk).unwrap();
    }
    assert_agree(&batched, &reference, 1e-12);
}

#[test]
fn a_large_offset_does_not_cost_precision() {
    // Mean 1e8, spread 1: naive Σx² − n·mean² would lose every digit; the
    // streaming update loses only what rounding near 1e8 (ulp 1.5e-8) costs.
    let mut r = testdata::gen(4);
    let rows: Vec<f64> = (0..2000).map(|_| 1e8 + testdata::normal(&mut r)).collect();
    let reference = Moments::from_rows(&rows, 1).unwrap();
    let mut pushed = Moments::new(1);
    for x in &rows {
        pushed.push(std::slice::from_ref(x)).unwrap();
    }
    assert_agree(&pushed, &reference, 1e-7);
    let var = reference.covariance(1).unwrap()[0];
    assert!((var - 1.0).abs() < 0.1, "{var}");
}

#[test]
fn updates_keep_m2_exactly_symmetric() {
    let k = 5;
    let mut r = testdata::gen(8);
    let rows = testdata::rows(&mut r, 300, k, 0.5);
    let mut m = Moments::new(k);
    for row in rows.chunks_exact(k).take(100) {
        m.push(row).unwrap();
    }
    m.push_batch(&rows[100 * k..]).unwrap();
    for i in 0..k {
        for j in 0..k {
            assert_eq!(m.m2()[i * k + j], m.m2()[j * k + i]);
        }
    }
}

#[test]
fn bad_input_is_rejected_and_changes_nothing() {
    let mut m = Moments::from_rows(&[1.0, 2.0, 3.0, 4.0], 2).unwrap();
    let before = m.clone();
    let err = m.push(&[1.0, f64::NAN]).unwrap_err();
    assert_eq!(
        err,
        StatsError::NonFinite {
            what: "vector",
            index: 1
        }
    );
    let err = m.push_batch(&[1.0, 2.0, f64::INFINITY, 0.0]).unwrap_err();
    assert_eq!(
        err,
        StatsError::NonFinite {
            what: "batch of rows",
            index: 2
        }
    );
    assert!(matches!(m.push(&[1.0]), Err(StatsError::Dimension { .. })));
    assert_eq!(
        m.push_batch(&[1.0, 2.0, 3.0]),
        Err(StatsError::RaggedBatch { dim: 2, len: 3 })
    );
    assert!(matches!(
        m.merge(&Moments::new(3)),
        Err(StatsError::Dimension { .. })
    ));
    assert_eq!(m, before);
    assert!(matches!(
        Moments::new(2).covariance(1),
        Err(StatsError::TooFewSamples {
            count: 0,
            needed: 2
        })
    ));
    assert!(before.covariance(2).is_err() && before.covariance(1).is_ok());
}

#[test]
fn empty_merges_are_identities() {
    let m = Moments::from_rows(&[1.0, 5.0, 2.0, 7.0], 2).unwrap();
    let mut a = Moments::new(2);
    a.merge(&m).unwrap();
    assert_eq!(a, m);
    a.merge(&Moments::new(2)).unwrap();
    assert_eq!(a, m);
    a.push_batch(&[]).unwrap();
    assert_eq!(a, m);
}

#[test]
fn serde_round_trip_and_validation() {
    let mut r = testdata::gen(2);
    let m = Moments::from_rows(&testdata::rows(&mut r, 50, 3, 0.3), 3).unwrap();
    let json = serde_json::to_string(&m).unwrap();
    let back: Moments = serde_json::from_str(&json).unwrap();
    assert_eq!(back, m);
    let bad = [
        r#"{"dim":2,"count":1,"mean":[0.0],"m2":[0,0,0,0]}"#,
        r#"{"dim":1,"count":2,"mean":[0.0],"m2":[-1.0]}"#,
        r#"{"dim":2,"count":2,"mean":[0,0],"m2":[1,2,3,1]}"#,
        r#"{"dim":1,"count":0,"mean":[1.0],"m2":[0.0]}"#,
        r#"{"dim":1,"count":1,"mean":[0.0],"m2":[0.0],"extra":1}"#,
    ];
    for s in bad {
        assert!(serde_json::from_str::<Moments>(s).is_err(), "accepted {s}");
    }
}
