//! Erasure coding over the parts of one observation: a systematic Reed-Solomon code over
//! GF(2^8) with a Cauchy parity matrix. `k` data parts go as they are, `m` parity parts after
//! them; any `k` of the `k + m` that arrive give the data back bit for bit (an erasure code:
//! the CRC has already told which parts are missing, so no error location is needed).
//!
//! Why not a crate: `reed-solomon-erasure` and `reed-solomon-simd` build their matrices and
//! shards in `Vec`s (alloc), and the controller has none. The code here is what an erasure
//! decoder for at most [`MAX_PARITY`] losses needs: the syndromes of the missing parts, one
//! `e x e` Cauchy system (`e <= 4`) inverted on the stack, and a 256-byte multiplication row
//! per coefficient, so decoding is table lookups, bounded by the buffer it is given.
//!
//! Why Cauchy: in `[I; C]` with `C[i][j] = 1 / (x_i + y_j)` (all `x_i`, `y_j` distinct) every
//! square submatrix of `C` is a Cauchy matrix, hence invertible, so every choice of `k`
//! surviving parts is solvable. Here `y_j = j` for data part `j` and `x_i = k + i` for parity
//! part `i` (part index `k + i`): the part's index is its field element.

/// Parity parts of one observation, at most: the losses the decoder can undo.
pub const MAX_PARITY: usize = 4;
/// Parts (data and parity) of one observation, at most: field elements `0..16` and a `u16`
/// presence mask with room.
pub const MAX_PARTS: usize = 16;

const POLY: u16 = 0x11d;

const fn tables() -> ([u8; 512], [u8; 256]) {
    let mut exp = [0u8; 512];
    let mut log = [0u8; 256];
    let mut x: u16 = 1;
    let mut i = 0;
    while i < 255 {
        exp[i] = x as u8;
        log[x as usize] = i as u8;
        x <<= 1;
        if x & 0x100 != 0 {
            x ^= POLY;
        }
        i += 1;
    }
    while i < 512 {
        exp[i] = exp[i - 255];
        i += 1;
    }
    (exp, log)
}

const TABLES: ([u8; 512], [u8; 256]) = tables();
static EXP: [u8; 512] = TABLES.0;
static LOG: [u8; 256] = TABLES.1;

/// Product in GF(2^8) (polynomial 0x11d, generator 2).
pub fn mul(a: u8, b: u8) -> u8 {
    if a == 0 || b == 0 {
        return 0;
    }
    let s = usize::from(LOG[usize::from(a)]) + usize::from(LOG[usize::from(b)]);
    EXP.get(s).copied().unwrap_or(0)
}

/// Multiplicative inverse; 0 for 0 (never asked for: Cauchy entries are non-zero).
pub fn inv(a: u8) -> u8 {
    if a == 0 {
        return 0;
    }
    EXP[255 - usize::from(LOG[usize::from(a)])]
}

/// The coefficient of data part `j` in parity part `i` of a `k`-data-part code.
pub fn coefficient(k: usize, i: usize, j: usize) -> u8 {
    // Both are below MAX_PARTS, so the elements are distinct bytes and their sum is non-zero.
    inv(((k + i) as u8) ^ (j as u8))
}

/// `dst[t] ^= c * src[t]` for every byte, through one 256-entry row of the product table.
fn mul_add(dst: &mut [u8], src: &[u8], c: u8) {
    if c == 0 {
        return;
    }
    let mut row = [0u8; 256];
    for (v, r) in row.iter_mut().enumerate() {
        *r = mul(c, v as u8);
    }
    for (d, s) in dst.iter_mut().zip(src) {
        *d ^= row[usize::from(*s)];
    }
}

/// Why a group of parts cannot give its data back.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FecError {
    /// Fewer than `k` parts arrived.
    TooFewParts,
    /// `k`, `m` or the buffer do not describe a code (`k == 0`, `m > MAX_PARITY`,
    /// `k + m > MAX_PARTS`, a buffer shorter than `(k + m) * len`).
    BadShape,
}

fn check_shape(k: usize, m: usize, len: usize, buf: usize) -> Result<(), FecError> {
    let parts = k + m;
    if k == 0 || m > MAX_PARITY || parts > MAX_PARTS || parts * len > buf {
        return Err(FecError::BadShape);
    }
    Ok(())
}

/// Computes the `m` parity parts of `buf`'s `k` data parts in place: part `r` is
/// `buf[r * len..(r + 1) * len]`, data parts first. What the host does before sending.
pub fn encode(k: usize, m: usize, len: usize, buf: &mut [u8]) -> Result<(), FecError> {
    check_shape(k, m, len, buf.len())?;
    let (data, parity) = buf.split_at_mut(k * len);
    for (i, p) in parity.chunks_mut(len).take(m).enumerate() {
        p.fill(0);
        for (j, d) in data.chunks(len).enumerate() {
            mul_add(p, d, coefficient(k, i, j));
        }
    }
    Ok(())
}

/// Restores the missing data parts of `buf` (layout as [`encode`]'s) from the parts whose bit
/// is set in `present` (bit `r`: part `r` arrived). Returns how many data parts it rebuilt.
/// Parity parts used are overwritten (with their syndromes): the buffer holds the data after.
pub fn recover(
    k: usize,
    m: usize,
    len: usize,
    buf: &mut [u8],
    present: u16,
) -> Result<usize, FecError> {
    check_shape(k, m, len, buf.len())?;
    let mut missing = [0usize; MAX_PARITY];
    let mut parity = [0usize; MAX_PARITY];
    let mut e = 0;
    for j in (0..k).filter(|j| present & (1 << j) == 0) {
        let Some(slot) = missing.get_mut(e) else {
            return Err(FecError::TooFewParts);
        };
        *slot = j;
        e += 1;
    }
    if e == 0 {
        return Ok(0);
    }
    let mut found = 0;
    for i in (0..m).filter(|i| present & (1 << (k + i)) != 0).take(e) {
        parity[found] = i;
        found += 1;
    }
    if found < e {
        return Err(FecError::TooFewParts);
    }
    let (missing, parity) = (&missing[..e], &parity[..e]);
    let (data, par) = buf.split_at_mut(k * len);
    // Syndromes: each chosen parity part minus the data parts that did arrive leaves the
    // missing parts' share, `C[P][E] * d_E`.
    for &i in parity {
        let Some(s) = par.get_mut(i * len..(i + 1) * len) else {
            return Err(FecError::BadShape);
        };
        for (j, d) in data.chunks(len).enumerate().take(k) {
            if !missing.contains(&j) {
                mul_add(s, d, coefficient(k, i, j));
            }
        }
    }
    let inverse = invert(e, |a, b| coefficient(k, parity[a], missing[b]));
    for (a, &j) in missing.iter().enumerate() {
        let Some(d) = data.get_mut(j * len..(j + 1) * len) else {
            return Err(FecError::BadShape);
        };
        d.fill(0);
        for (b, &i) in parity.iter().enumerate() {
            let s = par.get(i * len..(i + 1) * len).unwrap_or(&[]);
            mul_add(d, s, inverse[a][b]);
        }
    }
    Ok(e)
}

/// The inverse of the `e x e` matrix `at(row, col)` (a Cauchy matrix: always invertible), by
/// Gauss-Jordan elimination over GF(2^8).
fn invert(e: usize, at: impl Fn(usize, usize) -> u8) -> [[u8; MAX_PARITY]; MAX_PARITY] {
    type Row = [u8; MAX_PARITY];
    let mut a = [[0u8; MAX_PARITY]; MAX_PARITY];
    let mut x = [[0u8; MAX_PARITY]; MAX_PARITY];
    for (r, (ar, xr)) in a.iter_mut().zip(x.iter_mut()).enumerate().take(e) {
        for (c, v) in ar.iter_mut().enumerate().take(e) {
            *v = at(r, c);
        }
        xr[r] = 1;
    }
    // Entries past `e` stay zero through every row operation.
    let scale = |row: &mut Row, s: u8| row.iter_mut().for_each(|v| *v = mul(*v, s));
    let add = |row: &mut Row, src: &Row, f: u8| {
        row.iter_mut().zip(src).for_each(|(v, s)| *v ^= mul(f, *s));
    };
    for col in 0..e {
        let Some(pivot) = (col..e).find(|&r| a[r][col] != 0) else {
            // Not reached for a Cauchy matrix; leaves a wrong but bounded result.
            continue;
        };
        a.swap(col, pivot);
        x.swap(col, pivot);
        let s = inv(a[col][col]);
        scale(&mut a[col], s);
        scale(&mut x[col], s);
        let (pa, px) = (a[col], x[col]);
        for r in (0..e).filter(|&r| r != col) {
            let f = a[r][col];
            add(&mut a[r], &pa, f);
            add(&mut x[r], &px, f);
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use std::vec::Vec;

    use super::*;

    #[test]
    fn the_field_is_a_field() {
        for a in 1..=255u8 {
            assert_eq!(mul(a, inv(a)), 1, "{a}");
            assert_eq!(mul(a, 1), a);
        }
        // 2 generates: 2^8 = 0x11d - 0x100.
        assert_eq!(mul(0x80, 2), 0x1d);
        // Distributive over xor, for a spread of values.
        for (a, b, c) in [(3u8, 7u8, 200u8), (0x53, 0xca, 0x01), (255, 254, 253)] {
            assert_eq!(mul(a, b ^ c), mul(a, b) ^ mul(a, c));
        }
    }

    /// Every pattern of at most `m` lost parts, for every code up to 6 + 4, comes back whole.
    #[test]
    fn any_m_losses_are_undone() {
        let len = 5;
        for k in 1..=6 {
            for m in 0..=MAX_PARITY {
                let n = k + m;
                let mut sent: Vec<u8> = (0..n * len).map(|v| (v * 37 + k) as u8).collect();
                encode(k, m, len, &mut sent).unwrap();
                for lost in 0u16..(1 << n) {
                    let mut got = sent.clone();
                    for r in (0..n).filter(|r| lost & (1 << r) != 0) {
                        got[r * len..(r + 1) * len].fill(0xAA);
                    }
                    let result = recover(k, m, len, &mut got, !lost);
                    if lost.count_ones() as usize <= m {
                        let rebuilt = (0..k).filter(|j| lost & (1 << j) != 0).count();
                        assert_eq!(result, Ok(rebuilt), "k {k} m {m} lost {lost:b}");
                        assert_eq!(got[..k * len], sent[..k * len], "k {k} m {m} lost {lost:b}");
                    } else if (0..k).any(|j| lost & (1 << j) != 0) {
                        assert_eq!(result, Err(FecError::TooFewParts), "lost {lost:b}");
                    }
                }
            }
        }
    }

    #[test]
    fn shapes_that_are_no_code_are_refused() {
        let mut buf = [0u8; 64];
        assert_eq!(encode(0, 1, 4, &mut buf), Err(FecError::BadShape));
        assert_eq!(
            encode(2, MAX_PARITY + 1, 4, &mut buf),
            Err(FecError::BadShape)
        );
        assert_eq!(encode(13, 4, 1, &mut buf), Err(FecError::BadShape));
        assert_eq!(recover(4, 4, 9, &mut buf, 0), Err(FecError::BadShape));
        assert_eq!(recover(4, 2, 8, &mut buf, 0b11_0011), Ok(2));
    }
}
