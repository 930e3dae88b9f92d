//! Chunks and weights that the transport tests send and check.
#![allow(dead_code)]

use mlrl_shared::wire::{ChunkHeader, ChunkLayout, WeightsHeader, CHUNK_VERSION};

/// A small chunk layout (E=2, T=3, O=2, A=1, S=3: 44 values).
pub const SMALL: ChunkLayout = ChunkLayout {
    envs: 2,
    steps: 3,
    obs_dim: 2,
    action_dim: 1,
    state_dim: 3,
};

/// Walker-walk with 16 environments × 500 steps (O=24, A=6, S=19): the
/// size of a real chunk, 432 016 values (3.46 MB).
pub const WALKER: ChunkLayout = ChunkLayout {
    envs: 16,
    steps: 500,
    obs_dim: 24,
    action_dim: 6,
    state_dim: 19,
};

pub fn header(layout: ChunkLayout, actor: u32, sequence: u64, policy_version: u64) -> ChunkHeader {
    ChunkHeader {
        version: CHUNK_VERSION,
        actor,
        sequence,
        policy_version,
        envs: layout.envs as u32,
        steps: layout.steps as u32,
        obs_dim: layout.obs_dim as u32,
        action_dim: layout.action_dim as u32,
        state_dim: layout.state_dim as u32,
        _pad: 0,
    }
}

/// The payload of (actor, sequence): values with awkward bit patterns
/// (signed zeros, a NaN with a payload, subnormals, infinities) so that a
/// test compares bits, not numbers.
pub fn payload(len: usize, actor: u32, sequence: u64) -> Vec<f64> {
    (0..len)
        .map(|i| match i % 7 {
            0 => -0.0,
            1 => f64::from_bits(0x7ff8_0000_dead_beef),
            2 => f64::MIN_POSITIVE / 3.0,
            3 => f64::NEG_INFINITY,
            _ => (i as f64).sin() * 1e3 + actor as f64 * 1e6 + sequence as f64,
        })
        .collect()
}

pub fn bits(xs: &[f64]) -> Vec<u64> {
    xs.iter().map(|x| x.to_bits()).collect()
}

/// A filler for `publish_chunk` writing [`header`] and [`payload`].
pub fn fill(
    layout: ChunkLayout,
    actor: u32,
    sequence: u64,
    policy_version: u64,
) -> impl FnOnce(&mut ChunkHeader, &mut [f64]) {
    move |h, p| {
        *h = header(layout, actor, sequence, policy_version);
        p.copy_from_slice(&payload(layout.len(), actor, sequence));
    }
}

/// Weights of `version`: 3 policy values then 2 value-net values.
pub fn weights(version: u64) -> (WeightsHeader, Vec<f32>) {
    let header = WeightsHeader {
        version,
        policy_len: 3,
        value_len: 2,
        ..Default::default()
    };
    let v = version as f32;
    (header, vec![v, v + 0.5, -v, 1e-3 * v, f32::MAX])
}

pub const WEIGHTS_LEN: usize = 5;

pub fn stop(version: u64) -> WeightsHeader {
    WeightsHeader {
        version,
        stop: 1,
        ..Default::default()
    }
}
