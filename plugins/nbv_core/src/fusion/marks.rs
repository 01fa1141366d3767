//! The per-frame hit and miss bitsets that make a frame's effect independent of ray order.

use std::sync::atomic::{AtomicU64, Ordering};

use rayon::prelude::*;

/// Per-frame hit and miss marks, one bit per voxel each.
pub(crate) struct FrameMarks {
    pub(super) hit: Vec<AtomicU64>,
    pub(super) miss: Vec<AtomicU64>,
    /// Per-pixel 1 / (segment end − camera), componentwise, of the last frame (kept to avoid
    /// re-allocating 12 MB per frame): all that the exact cube test needs of a segment.
    pub(super) inv_d: Vec<[f64; 3]>,
    /// Per-pixel segment lengths (metres) as `f32`, −∞ without a segment: a 2 MB copy of the
    /// one field most voxel tests need, so they stay in cache (see [`super::voxel_centric`]).
    pub(super) lengths: Vec<f32>,
}

impl FrameMarks {
    pub(crate) fn new(voxels: usize) -> Self {
        let words = voxels.div_ceil(64);
        Self {
            hit: (0..words).map(|_| AtomicU64::new(0)).collect(),
            miss: (0..words).map(|_| AtomicU64::new(0)).collect(),
            inv_d: Vec::new(),
            lengths: Vec::new(),
        }
    }

    pub(crate) fn bytes(&self) -> usize {
        (self.hit.len() + self.miss.len()) * 8
            + self.inv_d.capacity() * std::mem::size_of::<[f64; 3]>()
            + self.lengths.capacity() * std::mem::size_of::<f32>()
    }

    pub(super) fn clear(&mut self) {
        self.hit.par_iter_mut().for_each(|w| *w.get_mut() = 0);
        self.miss.par_iter_mut().for_each(|w| *w.get_mut() = 0);
    }

    #[inline]
    pub(super) fn set(words: &[AtomicU64], idx: usize) {
        let w = &words[idx >> 6];
        let bit = 1u64 << (idx & 63);
        // Neighbouring rays cross the same voxels near the camera: a plain load first avoids
        // most of the (much slower) atomic read-modify-writes.
        if w.load(Ordering::Relaxed) & bit == 0 {
            w.fetch_or(bit, Ordering::Relaxed);
        }
    }

    /// Marks `len` consecutive voxels starting at `first` as missed (word-wise).
    pub(super) fn set_run(&self, first: usize, len: usize) {
        let (mut i, end) = (first, first + len);
        while i < end {
            let w = i >> 6;
            let b0 = i & 63;
            let n = (64 - b0).min(end - i);
            let mask = if n == 64 { u64::MAX } else { ((1u64 << n) - 1) << b0 };
            let word = &self.miss[w];
            if word.load(Ordering::Relaxed) & mask != mask {
                word.fetch_or(mask, Ordering::Relaxed);
            }
            i += n;
        }
    }

    pub(crate) fn hit_word(&self, w: usize) -> u64 {
        self.hit[w].load(Ordering::Relaxed)
    }

    pub(crate) fn miss_word(&self, w: usize) -> u64 {
        self.miss[w].load(Ordering::Relaxed)
    }

    pub(super) fn is_hit(&self, idx: usize) -> bool {
        self.hit[idx >> 6].load(Ordering::Relaxed) >> (idx & 63) & 1 == 1
    }

    pub(super) fn is_miss(&self, idx: usize) -> bool {
        self.miss[idx >> 6].load(Ordering::Relaxed) >> (idx & 63) & 1 == 1
    }
}
