//! The datagram CRC: CRC-32/MPEG-2 (polynomial 0x04C11DB7, init 0xFFFFFFFF, no reflection,
//! no final xor) fed 32-bit little-endian words, most significant bit first (the STM32
//! hardware CRC convention). A byte-wise CRC-32/MPEG-2 over the raw bytes gives a different
//! value.
//!
//! Two implementations with the same result: on x86-64 CPUs with carry-less multiplication
//! (PCLMULQDQ, detected at run time) the datagram is folded 64 bytes per step in four
//! independent lanes; everywhere else, and for short inputs, slicing-by-16 tables built at
//! compile time (16 KiB) fold four words per step.

/// The CRC-32/MPEG-2 generator polynomial.
pub const POLY: u32 = 0x04C1_1DB7;
/// The register's initial value.
pub const INIT: u32 = 0xFFFF_FFFF;
/// The value XORed into the CRC by the Go1's optional scrambling.
pub const GO1_SCRAMBLE_XOR: u32 = 0xEDCA_B9DE;

/// `TABLES[k][b]` = `b * x^(32 + 8 k) mod POLY`: the contribution of byte `b` when it still has
/// `4 + k` bytes to travel through the register.
static TABLES: [[u32; 256]; 16] = build_tables();

const fn build_tables() -> [[u32; 256]; 16] {
    let mut t = [[0u32; 256]; 16];
    let mut i = 0;
    while i < 256 {
        let mut c = (i as u32) << 24;
        let mut bit = 0;
        while bit < 8 {
            c = if c & 0x8000_0000 != 0 {
                (c << 1) ^ POLY
            } else {
                c << 1
            };
            bit += 1;
        }
        t[0][i] = c;
        i += 1;
    }
    let mut k = 1;
    while k < 16 {
        let mut i = 0;
        while i < 256 {
            let prev = t[k - 1][i];
            t[k][i] = (prev << 8) ^ t[0][(prev >> 24) as usize];
            i += 1;
        }
        k += 1;
    }
    t
}

/// The contribution of word `x` that still has `K / 4 + 1` words to travel through the
/// register: `x * x^(32 + 8 K) mod POLY`.
#[inline(always)]
fn fold<const K: usize>(x: u32) -> u32 {
    TABLES[K + 3][(x >> 24) as usize]
        ^ TABLES[K + 2][((x >> 16) & 0xFF) as usize]
        ^ TABLES[K + 1][((x >> 8) & 0xFF) as usize]
        ^ TABLES[K][(x & 0xFF) as usize]
}

#[inline(always)]
fn word(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// CRC over the whole little-endian 32-bit words of `data` (`data.len() / 4` words from offset
/// 0); trailing bytes that do not fill a word are ignored. No words gives `0xFFFFFFFF`.
///
/// For a datagram, pass the covered prefix: `&buf[..crc_coverage(buf.len())]`.
pub fn crc32_words(data: &[u8]) -> u32 {
    #[cfg(target_arch = "x86_64")]
    if data.len() >= clmul::MIN_LEN && std::arch::is_x86_feature_detected!("pclmulqdq") {
        // SAFETY: the CPU has PCLMULQDQ (checked just above); SSE2 is part of x86-64.
        return unsafe { clmul::crc32_words(data) };
    }
    crc32_words_portable(data)
}

/// [`crc32_words`] with the tables only (what CPUs without carry-less multiply run).
pub fn crc32_words_portable(data: &[u8]) -> u32 {
    continue_words(INIT, data)
}

/// Feeds the whole words of `data` into the register `crc` (table-driven).
fn continue_words(mut crc: u32, data: &[u8]) -> u32 {
    let mut quads = data.chunks_exact(16);
    for q in &mut quads {
        crc = fold::<12>(crc ^ word(q, 0))
            ^ fold::<8>(word(q, 4))
            ^ fold::<4>(word(q, 8))
            ^ fold::<0>(word(q, 12));
    }
    for w in quads.remainder().chunks_exact(4) {
        crc = fold::<0>(crc ^ word(w, 0));
    }
    crc
}

/// `x^n mod POLY`, for the folding constants.
#[cfg(target_arch = "x86_64")]
const fn xpow_mod(n: u32) -> u32 {
    let mut r: u32 = 1;
    let mut i = 0;
    while i < n {
        r = if r & 0x8000_0000 != 0 {
            (r << 1) ^ POLY
        } else {
            r << 1
        };
        i += 1;
    }
    r
}

/// Folding with carry-less multiplication. The register state is a 128-bit polynomial `X`
/// (four words, the earliest word in the top 32 bits); moving it past `n` more bits of input
/// is `X x^n`, and with `X = H x^64 + L` that is `H (x^(n+64) mod P) + L (x^n mod P)`: two
/// 64 x 32-bit carry-less products that fit 128 bits again. The final 128-bit state is reduced
/// with the tables, which also take the last words that do not fill 16 bytes.
#[cfg(target_arch = "x86_64")]
mod clmul {
    use super::{INIT, continue_words, fold, xpow_mod};
    use std::arch::x86_64::{
        __m128i, _mm_clmulepi64_si128, _mm_loadu_si128, _mm_set_epi32, _mm_set_epi64x,
        _mm_shuffle_epi32, _mm_xor_si128,
    };

    /// Below four 16-byte chunks per lane the tables are as fast.
    pub(super) const MIN_LEN: usize = 128;

    const K128: u32 = xpow_mod(128);
    const K192: u32 = xpow_mod(192);
    const K512: u32 = xpow_mod(512);
    const K576: u32 = xpow_mod(576);

    #[inline]
    #[target_feature(enable = "sse2")]
    fn load(chunk: &[u8]) -> __m128i {
        debug_assert_eq!(chunk.len(), 16);
        // SAFETY: every caller passes a 16-byte chunk (chunks_exact(16)); unaligned load.
        let v = unsafe { _mm_loadu_si128(chunk.as_ptr().cast::<__m128i>()) };
        // Memory holds w0 w1 w2 w3 (little-endian words); the polynomial wants w0 on top.
        _mm_shuffle_epi32::<0x1B>(v)
    }

    /// `x * x^n + next`, with `k = [x^n mod P, x^(n+64) mod P]` (low, high).
    #[inline]
    #[target_feature(enable = "pclmulqdq,sse2")]
    fn fold_into(x: __m128i, k: __m128i, next: __m128i) -> __m128i {
        let lo = _mm_clmulepi64_si128::<0x00>(x, k);
        let hi = _mm_clmulepi64_si128::<0x11>(x, k);
        _mm_xor_si128(_mm_xor_si128(lo, hi), next)
    }

    #[inline]
    #[target_feature(enable = "sse2")]
    fn constants(lo: u32, hi: u32) -> __m128i {
        _mm_set_epi64x(hi as i64, lo as i64)
    }

    /// # Safety
    /// The CPU must support PCLMULQDQ; `data` must hold at least [`MIN_LEN`] bytes.
    #[target_feature(enable = "pclmulqdq,sse2")]
    pub(super) unsafe fn crc32_words(data: &[u8]) -> u32 {
        let body = data.len() / 16 * 16;
        let first = |k: usize| load(&data[16 * k..16 * k + 16]);
        // The register's initial value enters as an XOR into the first word.
        let init = _mm_set_epi32(INIT as i32, 0, 0, 0);
        let mut lanes = [_mm_xor_si128(first(0), init), first(1), first(2), first(3)];
        let by_64_bytes = constants(K512, K576);
        let mut rest = data[64..body].chunks_exact(64);
        for block in &mut rest {
            for (k, lane) in lanes.iter_mut().enumerate() {
                *lane = fold_into(*lane, by_64_bytes, load(&block[16 * k..16 * k + 16]));
            }
        }
        let by_16_bytes = constants(K128, K192);
        let mut x = lanes[0];
        for lane in &lanes[1..] {
            x = fold_into(x, by_16_bytes, *lane);
        }
        for chunk in rest.remainder().chunks_exact(16) {
            x = fold_into(x, by_16_bytes, load(chunk));
        }
        // SAFETY: __m128i and [u32; 4] have the same size; every bit pattern is valid.
        let w: [u32; 4] = unsafe { std::mem::transmute::<__m128i, [u32; 4]>(x) };
        // X x^32 mod P for X = w3 w2 w1 w0 (top word first), then the remaining words.
        let crc = fold::<12>(w[3]) ^ fold::<8>(w[2]) ^ fold::<4>(w[1]) ^ fold::<0>(w[0]);
        continue_words(crc, &data[body..])
    }
}

/// Number of leading bytes a datagram of `len` bytes protects with its CRC: the first
/// `floor(len / 4) - 1` words (0 for datagrams shorter than 8 bytes). The CRC itself sits in
/// the last 4 bytes; the bytes in between are not protected.
pub const fn crc_coverage(len: usize) -> usize {
    let words = len / 4;
    if words == 0 { 0 } else { (words - 1) * 4 }
}

/// The Go1's optional CRC scrambling, as the u32 to store little-endian: the CRC is XORed
/// with [`GO1_SCRAMBLE_XOR`] and its little-endian bytes `b0 b1 b2 b3` are stored as
/// `b1 b2 b3 b0`.
pub const fn go1_scramble_crc(crc: u32) -> u32 {
    let [b0, b1, b2, b3] = (crc ^ GO1_SCRAMBLE_XOR).to_le_bytes();
    u32::from_le_bytes([b1, b2, b3, b0])
}

/// Inverse of [`go1_scramble_crc`]: the plain CRC from the stored (little-endian) u32.
pub const fn go1_unscramble_crc(stored: u32) -> u32 {
    let [s0, s1, s2, s3] = stored.to_le_bytes();
    u32::from_le_bytes([s3, s0, s1, s2]) ^ GO1_SCRAMBLE_XOR
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bit-at-a-time reference, straight from the definition (MSB first per word).
    fn reference(words: &[u32]) -> u32 {
        let mut crc = INIT;
        for &w in words {
            for bit in (0..32).rev() {
                let in_bit = (w >> bit) & 1;
                let top = crc >> 31;
                crc <<= 1;
                if top ^ in_bit != 0 {
                    crc ^= POLY;
                }
            }
        }
        crc
    }

    fn words_to_bytes(words: &[u32]) -> Vec<u8> {
        words.iter().flat_map(|w| w.to_le_bytes()).collect()
    }

    #[test]
    fn documented_vectors() {
        assert_eq!(crc32_words(&[]), 0xFFFF_FFFF);
        assert_eq!(crc32_words(&[0, 0, 0, 0]), 0xC704_DD7B);
        assert_eq!(crc32_words(&[0xFF; 4]), 0x0000_0000);
        assert_eq!(crc32_words(&[1, 2, 3, 4]), 0x1DAB_E74F);
        assert_eq!(crc32_words(&[0, 1, 2, 3, 4, 5, 6, 7]), 0x9C08_808D);
        assert_eq!(crc32_words(&[0; 151 * 4]), 0xC003_8EC9);
        assert_eq!(crc32_words(&[0; 191 * 4]), 0xC54D_CDDD);
        assert_eq!(crc32_words(&[0; 152 * 4]), 0xE7CD_1C3B);
    }

    #[test]
    fn trailing_partial_word_is_ignored() {
        assert_eq!(crc32_words(&[1, 2, 3, 4, 9, 9, 9]), 0x1DAB_E74F);
        assert_eq!(crc32_words(&[9, 9, 9]), 0xFFFF_FFFF);
    }

    #[test]
    fn bytewise_mpeg2_over_raw_bytes_differs() {
        // The trap the format documents: a plain byte-wise CRC over 01 02 03 04 is not it.
        let bytewise = reference(&[0x0102_0304]);
        assert_ne!(bytewise, crc32_words(&[1, 2, 3, 4]));
        assert_eq!(reference(&[0x0403_0201]), crc32_words(&[1, 2, 3, 4]));
    }

    #[test]
    fn table_matches_bitwise_reference_for_odd_and_even_word_counts() {
        let mut state = 0x1234_5678u32;
        for n in 0..40 {
            let words: Vec<u32> = (0..n)
                .map(|_| {
                    state ^= state << 13;
                    state ^= state >> 17;
                    state ^= state << 5;
                    state
                })
                .collect();
            assert_eq!(
                crc32_words(&words_to_bytes(&words)),
                reference(&words),
                "n = {n}"
            );
        }
    }

    #[test]
    fn carryless_path_matches_the_tables_for_every_length() {
        let mut state = 0x9E37_79B9u32;
        let data: Vec<u8> = (0..1100)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 17;
                state ^= state << 5;
                state as u8
            })
            .collect();
        for len in 0..data.len() {
            let d = &data[..len];
            assert_eq!(crc32_words(d), crc32_words_portable(d), "len = {len}");
            #[cfg(target_arch = "x86_64")]
            if len >= clmul::MIN_LEN && std::arch::is_x86_feature_detected!("pclmulqdq") {
                // SAFETY: feature and length checked.
                let fast = unsafe { clmul::crc32_words(d) };
                assert_eq!(fast, crc32_words_portable(d), "len = {len}");
            }
        }
    }

    #[test]
    fn carryless_path_matches_the_bitwise_definition() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("pclmulqdq") {
            let words: Vec<u32> = (0..200u32).map(|i| i.wrapping_mul(0x0101_0101)).collect();
            let bytes = words_to_bytes(&words);
            // SAFETY: feature checked, 800 bytes.
            assert_eq!(unsafe { clmul::crc32_words(&bytes) }, reference(&words));
        }
    }

    #[test]
    fn coverage_matches_documented_word_counts() {
        assert_eq!(crc_coverage(610), 151 * 4);
        assert_eq!(crc_coverage(771), 191 * 4);
        assert_eq!(crc_coverage(614), 152 * 4);
        assert_eq!(crc_coverage(807), 200 * 4);
        assert_eq!(crc_coverage(3), 0);
        assert_eq!(crc_coverage(7), 0);
    }

    #[test]
    fn scramble_inverts() {
        for crc in [0u32, 1, 0x347F_F0E2, 0xFFFF_FFFF, 0x8000_0001] {
            assert_eq!(go1_unscramble_crc(go1_scramble_crc(crc)), crc);
        }
        assert_ne!(go1_scramble_crc(0x347F_F0E2), 0x347F_F0E2);
    }
}
