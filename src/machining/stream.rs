//! The drop-cutter's toolpath as a stream of lines (issue 14: at 300×300 facets the reduced
//! toolpath is millions of points, so no stage holds it whole as a value).
//!
//! The drop-cutter writes its lines, in cutting order, into a byte stream of this layout
//! (**version 1**, every field a little-endian 64-bit word, so every point is 8-aligned):
//!
//! ```text
//! word 0          magic  b"GLINTTP\0"
//! word 1          layout version (1)
//! word 2          pass count P
//! words 3..3+P    line count of each pass
//! then, for every pass in order and every line of it in cutting order:
//!   n             points in the line (u64)
//!   3·n           the points' x, y, z (f64, G-code frame, mm), in cutting order
//! ```
//!
//! Everything else — per pass the axis, kind, steps, positions per line and line count; the
//! steep facets, the design top, the panel size — is the small [`ToolpathMeta`], which the
//! stage keeps as its value beside the stream's blob. Readers never copy the points: a
//! [`ToolpathView`] borrows the stream's words (a memory map of the blob, in the pipeline)
//! and hands out each line as a `&[[f64; 3]]`. The pure core reads only views, never a file;
//! [`Toolpath`] is the same stream held in memory, for tests and benchmarks.

use std::borrow::Cow;
use std::io::Write;

use serde::{Deserialize, Serialize};

use super::{invalid, Axis, MachiningError};

/// The stream's first word: `b"GLINTTP\0"`.
pub const MAGIC: [u8; 8] = *b"GLINTTP\0";
/// The layout version written and read here.
pub const LAYOUT_VERSION: u64 = 1;

/// What a pass is for.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum PassKind {
    /// Z-level roughing at the given level (G-code frame).
    Rough { level_mm: f64 },
    /// Finishing raster: tool on the drop-cutter surface.
    Finish,
}

/// One raster pass, without its points: scan lines in cutting order (already reversed for
/// zig-zag / one-way direction), whose points are in the stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PassInfo {
    pub axis: Axis,
    pub kind: PassKind,
    /// Actual spacing of positions along a line (≤ the requested step).
    pub step_along_mm: f64,
    /// Actual spacing of the lines.
    pub step_across_mm: f64,
    /// Positions per line before point reduction.
    pub n_along: usize,
    /// Scan lines in the pass.
    pub n_lines: usize,
}

/// The drop-cutter result for a panel (tile × repeat), except the points.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ToolpathMeta {
    pub passes: Vec<PassInfo>,
    /// Facets steeper than the flank can cut (index `y * w + x` in the tile); material is
    /// left on them.
    pub steep_facets: Vec<usize>,
    /// Design z of the G-code Z = 0 (the design's top): design z = G-code z + `top_mm`.
    pub top_mm: f64,
    /// Panel size in x and y (tile size × repeat).
    pub size_mm: [f64; 2],
    /// Tool positions computed (all passes), for throughput figures.
    pub positions: u64,
    /// `Some(tol)` when the lines were reduced with [`super::reduce_line`].
    pub reduced_tolerance_mm: Option<f64>,
}

fn words_le(words: impl IntoIterator<Item = u64>) -> Vec<u8> {
    words.into_iter().flat_map(u64::to_le_bytes).collect()
}

/// Write the stream's header for `meta`'s passes.
pub fn write_header(meta: &ToolpathMeta, out: &mut dyn Write) -> std::io::Result<()> {
    let head = [
        u64::from_le_bytes(MAGIC),
        LAYOUT_VERSION,
        meta.passes.len() as u64,
    ];
    let counts = meta.passes.iter().map(|p| p.n_lines as u64);
    out.write_all(&words_le(head.into_iter().chain(counts)))
}

/// Append one line's encoding (count, then points) to `buf`.
pub fn encode_line(line: &[[f64; 3]], buf: &mut Vec<u8>) {
    buf.extend_from_slice(&(line.len() as u64).to_le_bytes());
    for p in line {
        for v in p {
            buf.extend_from_slice(&v.to_le_bytes());
        }
    }
}

/// The stream's bytes as native words: borrowed when they already are (8-aligned, on a
/// little-endian machine: a memory map always is), decoded otherwise. `None` when the
/// length is not whole words.
pub fn stream_words(bytes: &[u8]) -> Option<Cow<'_, [u64]>> {
    if !bytes.len().is_multiple_of(8) {
        return None;
    }
    if cfg!(target_endian = "little") {
        if let Ok(w) = bytemuck::try_cast_slice::<u8, u64>(bytes) {
            return Some(Cow::Borrowed(w));
        }
    }
    Some(Cow::Owned(
        bytes
            .chunks_exact(8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
            .collect(),
    ))
}

/// Where each line's points start (in words) and how many there are, per pass: checked
/// once against the metadata and the stream's length, so a view's lookups cannot fail.
#[derive(Debug, Clone, PartialEq)]
pub struct LineIndex {
    lines: Vec<Vec<(usize, usize)>>,
    words: usize,
}

fn damaged(detail: String) -> MachiningError {
    invalid("toolpath stream", detail)
}

impl LineIndex {
    /// Index a stream's words; an error when they are not the layout above, not
    /// [`LAYOUT_VERSION`], or do not hold `meta`'s passes and lines exactly.
    pub fn new(meta: &ToolpathMeta, words: &[u64]) -> Result<Self, MachiningError> {
        let head = 3 + meta.passes.len();
        if words.len() < head || words[0] != u64::from_le_bytes(MAGIC) {
            return Err(damaged("not a glint toolpath stream".into()));
        }
        if words[1] != LAYOUT_VERSION {
            return Err(damaged(format!(
                "layout version {} (this glint reads {LAYOUT_VERSION})",
                words[1]
            )));
        }
        if words[2] != meta.passes.len() as u64 {
            return Err(damaged(format!(
                "{} passes, the toolpath has {}",
                words[2],
                meta.passes.len()
            )));
        }
        let mut at = head;
        let mut lines = Vec::with_capacity(meta.passes.len());
        for (k, pass) in meta.passes.iter().enumerate() {
            if words[3 + k] != pass.n_lines as u64 {
                return Err(damaged(format!("pass {} line count", k + 1)));
            }
            let mut starts = Vec::with_capacity(pass.n_lines);
            for _ in 0..pass.n_lines {
                let n = *words
                    .get(at)
                    .ok_or_else(|| damaged("the stream ends inside a pass".into()))?;
                let end = usize::try_from(n)
                    .ok()
                    .and_then(|n| n.checked_mul(3))
                    .and_then(|w| w.checked_add(at + 1))
                    .filter(|&end| end <= words.len())
                    .ok_or_else(|| damaged("a line runs past the stream's end".into()))?;
                starts.push((at + 1, n as usize));
                at = end;
            }
            lines.push(starts);
        }
        if at != words.len() {
            return Err(damaged(format!(
                "{} words after the last line",
                words.len() - at
            )));
        }
        Ok(LineIndex {
            lines,
            words: words.len(),
        })
    }
}

/// A toolpath read in place: the metadata and, line by line, the points of the stream.
#[derive(Clone, Copy)]
pub struct ToolpathView<'a> {
    pub meta: &'a ToolpathMeta,
    words: &'a [u64],
    index: &'a LineIndex,
}

impl<'a> ToolpathView<'a> {
    /// `index` must be [`LineIndex::new`] of the same `meta` and `words`.
    pub fn new(meta: &'a ToolpathMeta, words: &'a [u64], index: &'a LineIndex) -> Self {
        assert!(
            index.words == words.len() && index.lines.len() == meta.passes.len(),
            "the line index was made for this stream"
        );
        ToolpathView { meta, words, index }
    }

    /// The passes in cutting order.
    pub fn passes(&self) -> impl ExactSizeIterator<Item = PassView<'a>> + 'a {
        let (meta, words, index) = (self.meta, self.words, self.index);
        meta.passes
            .iter()
            .zip(&index.lines)
            .map(move |(info, starts)| PassView {
                info,
                words,
                starts,
            })
    }

    /// Every point of every line, in cutting order.
    pub fn points(&self) -> impl Iterator<Item = &'a [f64; 3]> + 'a {
        self.passes().flat_map(|p| p.lines().flatten())
    }

    /// Lowest and highest tip z over all points (G-code frame).
    pub fn z_range(&self) -> (f64, f64) {
        self.points()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p[2]), hi.max(p[2]))
            })
    }

    /// Points in all lines.
    pub fn point_count(&self) -> usize {
        self.passes()
            .map(|p| p.lines().map(<[_]>::len).sum::<usize>())
            .sum()
    }
}

/// One pass of a [`ToolpathView`].
#[derive(Clone, Copy)]
pub struct PassView<'a> {
    pub info: &'a PassInfo,
    words: &'a [u64],
    starts: &'a [(usize, usize)],
}

impl<'a> PassView<'a> {
    /// Line `i` (cutting order): its points, borrowed from the stream.
    pub fn line(&self, i: usize) -> &'a [[f64; 3]] {
        let (start, n) = self.starts[i];
        bytemuck::cast_slice(&self.words[start..start + 3 * n])
    }

    /// The lines in cutting order.
    pub fn lines(self) -> impl ExactSizeIterator<Item = &'a [[f64; 3]]> + 'a {
        (0..self.starts.len()).map(move |i| self.line(i))
    }
}

/// A toolpath whose stream is in memory (what the pure [`super::drop_cutter`] returns, for
/// tests and benchmarks): the same bytes as the stage's blob, read through the same view.
#[derive(Debug, Clone, PartialEq)]
pub struct Toolpath {
    pub meta: ToolpathMeta,
    words: Vec<u64>,
    index: LineIndex,
}

impl Toolpath {
    /// Read a stream's bytes (see the module's layout) for `meta`.
    pub fn from_bytes(meta: ToolpathMeta, bytes: &[u8]) -> Result<Self, MachiningError> {
        let words = stream_words(bytes)
            .ok_or_else(|| damaged("not whole words".into()))?
            .into_owned();
        let index = LineIndex::new(&meta, &words)?;
        Ok(Toolpath { meta, words, index })
    }

    /// A toolpath of the given lines per pass (`meta`'s line counts are set from them).
    pub fn from_lines(
        mut meta: ToolpathMeta,
        lines: &[Vec<Vec<[f64; 3]>>],
    ) -> Result<Self, MachiningError> {
        if lines.len() != meta.passes.len() {
            return Err(invalid("toolpath", "one list of lines per pass"));
        }
        for (p, l) in meta.passes.iter_mut().zip(lines) {
            p.n_lines = l.len();
        }
        let mut bytes = Vec::new();
        write_header(&meta, &mut bytes).map_err(|e| MachiningError::Io(e.to_string()))?;
        for line in lines.iter().flatten() {
            encode_line(line, &mut bytes);
        }
        Self::from_bytes(meta, &bytes)
    }

    pub fn view(&self) -> ToolpathView<'_> {
        ToolpathView::new(&self.meta, &self.words, &self.index)
    }

    /// The stream's bytes (little-endian), as the stage's blob holds them.
    pub fn bytes(&self) -> Vec<u8> {
        words_le(self.words.iter().copied())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta(lines: &[usize]) -> ToolpathMeta {
        ToolpathMeta {
            passes: lines
                .iter()
                .map(|&n| PassInfo {
                    axis: Axis::Y,
                    kind: PassKind::Finish,
                    step_along_mm: 0.1,
                    step_across_mm: 0.2,
                    n_along: 4,
                    n_lines: n,
                })
                .collect(),
            steep_facets: vec![3],
            top_mm: 1.5,
            size_mm: [2.0, 1.0],
            positions: 12,
            reduced_tolerance_mm: None,
        }
    }

    #[test]
    fn lines_read_back_as_written_with_the_documented_layout() {
        let lines = vec![
            vec![vec![[0.0, 0.5, -0.25], [1.0, 0.5, -1.0 / 3.0]], vec![]],
            vec![vec![[0.2, 0.0, -0.1]]],
        ];
        let tp = Toolpath::from_lines(meta(&[0, 0]), &lines).unwrap();
        assert_eq!(tp.meta.passes[0].n_lines, 2);
        let bytes = tp.bytes();
        // Header: magic, version, 2 passes, 2 and 1 lines; then 3 lines of 2, 0, 1 points.
        assert_eq!(&bytes[..8], b"GLINTTP\0");
        assert_eq!(bytes[8..16], 1u64.to_le_bytes());
        assert_eq!(bytes[16..24], 2u64.to_le_bytes());
        assert_eq!(bytes[24..32], 2u64.to_le_bytes());
        assert_eq!(bytes[32..40], 1u64.to_le_bytes());
        assert_eq!(bytes[40..48], 2u64.to_le_bytes());
        assert_eq!(bytes[48..56], 0.0f64.to_le_bytes());
        assert_eq!(bytes[64..72], (-0.25f64).to_le_bytes());
        assert_eq!(bytes.len(), 8 * (5 + 1 + 6 + 1 + 1 + 3));
        let v = tp.view();
        let read: Vec<Vec<Vec<[f64; 3]>>> = v
            .passes()
            .map(|p| p.lines().map(<[_]>::to_vec).collect())
            .collect();
        assert_eq!(read, lines);
        assert_eq!(v.z_range(), (-1.0 / 3.0, -0.1));
        assert_eq!(v.point_count(), 3);
        // Bytes at an odd address (not viewable in place) read the same.
        let mut shifted = vec![0u8; bytes.len() + 1];
        shifted[1..].copy_from_slice(&bytes);
        let again = Toolpath::from_bytes(tp.meta.clone(), &shifted[1..]).unwrap();
        assert_eq!(again, tp);
    }

    #[test]
    fn a_damaged_stream_is_an_error_not_a_panic() {
        let lines = vec![vec![vec![[0.0, 0.5, -0.25], [1.0, 0.5, -0.5]]]];
        let tp = Toolpath::from_lines(meta(&[0]), &lines).unwrap();
        let good = tp.bytes();
        let m = tp.meta.clone();
        let read = |b: &[u8], m: &ToolpathMeta| Toolpath::from_bytes(m.clone(), b);
        assert!(read(&good, &m).is_ok());
        assert!(read(&good[..good.len() - 8], &m).is_err(), "short");
        assert!(
            read(&good[..good.len() - 3], &m).is_err(),
            "not whole words"
        );
        let mut long = good.clone();
        long.extend_from_slice(&[0; 8]);
        assert!(read(&long, &m).is_err(), "trailing words");
        let mut bad = good.clone();
        bad[0] ^= 1;
        assert!(read(&bad, &m).is_err(), "magic");
        let mut v2 = good.clone();
        v2[8] = 2;
        let e = read(&v2, &m).unwrap_err().to_string();
        assert!(e.contains("layout version 2"), "{e}");
        let mut huge = good.clone();
        huge[32..40].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(read(&huge, &m).is_err(), "a count past the end");
        let mut other = m.clone();
        other.passes[0].n_lines = 2;
        assert!(read(&good, &other).is_err(), "the metadata's line count");
        other.passes.push(other.passes[0].clone());
        assert!(read(&good, &other).is_err(), "the metadata's pass count");
    }
}
