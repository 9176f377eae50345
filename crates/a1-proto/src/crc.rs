//! The datagram CRC: CRC-32/MPEG-2 (polynomial 0x04C11DB7, init 0xFFFFFFFF, no reflection,
//! no final xor) fed 32-bit little-endian words, most significant bit first (the STM32
//! hardware CRC convention). A byte-wise CRC-32/MPEG-2 over the raw bytes gives a different
//! value.
//!
//! Implemented with slicing-by-16 tables built at compile time (16 KiB): each step folds four
//! words, which keeps the dependency chain short.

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
    let mut crc = INIT;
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
