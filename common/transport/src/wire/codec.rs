//! Byte-level helpers shared by the message codecs: a bounds-checked writer over an output
//! buffer, a bounds-checked reader over a payload, the postcard-encoded "meta" block that opens
//! every bulk payload, and raw little-endian conversions for bulk arrays.
//!
//! Bulk payload layout: `meta_len u32 | meta (postcard) | zero padding to 8 | raw sections`.
//! Offsets are relative to the start of the frame, which is 8-aligned after the 24-byte header.

use super::{HEADER_LEN, WireError};
use serde::{Serialize, de::DeserializeOwned};

/// Rounds `n` up to a multiple of `align` (a power of two).
pub(crate) fn align_up(n: usize, align: usize) -> usize {
    (n + align - 1) & !(align - 1)
}

/// Length of the `meta_len | meta | padding` block that starts a bulk payload.
pub(crate) fn meta_block_len(meta_len: usize) -> usize {
    align_up(HEADER_LEN + 4 + meta_len, 8) - HEADER_LEN
}

/// Serializes the meta struct of a bulk payload.
pub(crate) fn meta_bytes<T: Serialize>(kind: &'static str, meta: &T) -> Result<Vec<u8>, WireError> {
    postcard::to_stdvec(meta).map_err(|e| WireError::unencodable(kind, e.to_string()))
}

/// A cursor that writes into a pre-sized output buffer.
pub(crate) struct Writer<'a> {
    buf: &'a mut [u8],
    pos: usize,
}

impl<'a> Writer<'a> {
    pub(crate) fn new(buf: &'a mut [u8]) -> Self {
        Self { buf, pos: 0 }
    }

    pub(crate) fn position(&self) -> usize {
        self.pos
    }

    /// The next `n` bytes of the output, advanced past.
    pub(crate) fn next(&mut self, n: usize) -> &mut [u8] {
        let out = &mut self.buf[self.pos..self.pos + n];
        self.pos += n;
        out
    }

    pub(crate) fn put(&mut self, bytes: &[u8]) {
        self.next(bytes.len()).copy_from_slice(bytes);
    }

    /// Zero bytes up to frame offset `align`.
    pub(crate) fn pad_to(&mut self, align: usize) {
        let target = align_up(self.pos, align);
        self.next(target - self.pos).fill(0);
    }

    /// `meta_len u32 | meta | zero padding to 8`.
    pub(crate) fn put_meta(&mut self, meta: &[u8]) {
        self.put(&(meta.len() as u32).to_le_bytes());
        self.put(meta);
        self.pad_to(8);
    }

    /// Little-endian f32 values (one memcpy on little-endian machines).
    pub(crate) fn put_f32s(&mut self, values: &[f32]) {
        let out = self.next(values.len() * 4);
        if cfg!(target_endian = "little") {
            out.copy_from_slice(f32_bytes(values));
            return;
        }
        for (dst, v) in out.chunks_exact_mut(4).zip(values) {
            dst.copy_from_slice(&v.to_le_bytes());
        }
    }
}

/// A cursor over a frame (positions are frame offsets; reading starts after the header).
pub(crate) struct Reader<'a> {
    frame: &'a [u8],
    pos: usize,
    kind: &'static str,
}

impl<'a> Reader<'a> {
    pub(crate) fn new(frame: &'a [u8], kind: &'static str) -> Self {
        Self { frame, pos: HEADER_LEN, kind }
    }

    pub(crate) fn remaining(&self) -> usize {
        self.frame.len() - self.pos
    }

    pub(crate) fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], WireError> {
        if n > self.remaining() {
            return Err(WireError::malformed(
                self.kind,
                format!("{what} needs {n} bytes, {} remain", self.remaining()),
            ));
        }
        let out = &self.frame[self.pos..self.pos + n];
        self.pos += n;
        Ok(out)
    }

    pub(crate) fn skip_to(&mut self, align: usize) -> Result<(), WireError> {
        let target = align_up(self.pos, align);
        self.take(target - self.pos, "padding").map(|_| ())
    }

    /// Reads the `meta_len | meta | padding` block.
    pub(crate) fn meta<T: DeserializeOwned>(&mut self) -> Result<T, WireError> {
        let len_bytes = self.take(4, "meta length")?;
        let len = u32::from_le_bytes(len_bytes.try_into().expect("4 bytes")) as usize;
        let bytes = self.take(len, "meta block")?;
        let meta = postcard::from_bytes(bytes)
            .map_err(|e| WireError::malformed(self.kind, format!("meta block: {e}")))?;
        self.skip_to(8)?;
        Ok(meta)
    }

    /// Refuses trailing bytes after the last section.
    pub(crate) fn finish(&self) -> Result<(), WireError> {
        if self.remaining() != 0 {
            return Err(WireError::malformed(
                self.kind,
                format!("{} trailing bytes after the last section", self.remaining()),
            ));
        }
        Ok(())
    }
}

/// The bytes of `values` in memory order.
fn f32_bytes(values: &[f32]) -> &[u8] {
    // SAFETY: f32 has no padding and u8 no alignment requirement; the slice covers exactly the
    // values' bytes, borrowed for as long as the values.
    unsafe {
        std::slice::from_raw_parts(values.as_ptr().cast::<u8>(), std::mem::size_of_val(values))
    }
}

/// Little-endian f32 bytes to values (`bytes.len()` must be a multiple of 4); one memcpy on
/// little-endian machines.
pub(crate) fn f32s_from_le(bytes: &[u8], out: &mut [f32]) {
    if cfg!(target_endian = "little") && bytes.len() == out.len() * 4 {
        // SAFETY: every bit pattern is a valid f32; the byte view covers exactly `out`, which
        // stays mutably borrowed (and unused otherwise) while it lives.
        let dst =
            unsafe { std::slice::from_raw_parts_mut(out.as_mut_ptr().cast::<u8>(), bytes.len()) };
        dst.copy_from_slice(bytes);
        return;
    }
    for (dst, src) in out.iter_mut().zip(bytes.chunks_exact(4)) {
        *dst = f32::from_le_bytes(src.try_into().expect("4 bytes"));
    }
}

/// `a * b * …` with overflow reported as a malformed payload.
pub(crate) fn checked_product(kind: &'static str, factors: &[u64]) -> Result<usize, WireError> {
    let mut total: u64 = 1;
    for &f in factors {
        total = total
            .checked_mul(f)
            .ok_or_else(|| WireError::malformed(kind, "section size overflows"))?;
    }
    usize::try_from(total).map_err(|_| WireError::malformed(kind, "section size overflows"))
}
