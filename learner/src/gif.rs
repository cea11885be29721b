//! A small animated-GIF writer (GIF89a, LZW), for `maxent eval --video`: RGB frames quantized to
//! one fixed global palette (6 × 7 × 6 levels of red, green and blue, plus four greys), looped.
//!
//! Written from the GIF89a specification: a logical screen descriptor with the global colour
//! table, the NETSCAPE2.0 application extension for looping, then per frame a graphic control
//! extension (the delay), an image descriptor and the LZW-compressed indices in sub-blocks of
//! at most 255 bytes.

use std::io::{self, Write};

const R_LEVELS: u32 = 6;
const G_LEVELS: u32 = 7;
const B_LEVELS: u32 = 6;

/// The palette: 252 colours of the cube, then 4 greys (256 entries, 768 bytes).
fn palette() -> Vec<u8> {
    let level = |i: u32, n: u32| ((i * 255 + (n - 1) / 2) / (n - 1)) as u8;
    let mut p = Vec::with_capacity(768);
    for r in 0..R_LEVELS {
        for g in 0..G_LEVELS {
            for b in 0..B_LEVELS {
                p.extend([level(r, R_LEVELS), level(g, G_LEVELS), level(b, B_LEVELS)]);
            }
        }
    }
    for v in [64u8, 128, 160, 192] {
        p.extend([v, v, v]);
    }
    p
}

/// The palette index nearest to an RGB pixel (per channel on the cube).
fn index(r: u8, g: u8, b: u8) -> u8 {
    let q = |v: u8, n: u32| (v as u32 * (n - 1) + 127) / 255;
    (q(r, R_LEVELS) * G_LEVELS * B_LEVELS + q(g, G_LEVELS) * B_LEVELS + q(b, B_LEVELS)) as u8
}

/// Writes frames of `width × height` RGB bytes as an animated GIF, `delay_cs` hundredths of a
/// second each.
pub struct GifWriter<W: Write> {
    out: W,
    width: u16,
    height: u16,
    delay_cs: u16,
}

impl<W: Write> GifWriter<W> {
    pub fn new(mut out: W, width: u16, height: u16, delay_cs: u16) -> io::Result<Self> {
        out.write_all(b"GIF89a")?;
        out.write_all(&width.to_le_bytes())?;
        out.write_all(&height.to_le_bytes())?;
        // Global colour table present, 8 bits of colour resolution, 256 entries.
        out.write_all(&[0xF7, 0, 0])?;
        out.write_all(&palette())?;
        // Loop forever.
        out.write_all(&[0x21, 0xFF, 0x0B])?;
        out.write_all(b"NETSCAPE2.0")?;
        out.write_all(&[0x03, 0x01, 0x00, 0x00, 0x00])?;
        Ok(Self {
            out,
            width,
            height,
            delay_cs,
        })
    }

    /// Appends one frame (`rgb`: height × width × 3 bytes, row-major).
    pub fn frame(&mut self, rgb: &[u8]) -> io::Result<()> {
        let (w, h) = (self.width as usize, self.height as usize);
        if rgb.len() != w * h * 3 {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("a {w}×{h} frame has {} bytes, not {}", w * h * 3, rgb.len()),
            ));
        }
        let indices: Vec<u8> = rgb
            .chunks_exact(3)
            .map(|p| index(p[0], p[1], p[2]))
            .collect();
        let d = self.delay_cs.to_le_bytes();
        self.out
            .write_all(&[0x21, 0xF9, 0x04, 0x00, d[0], d[1], 0x00, 0x00])?;
        self.out.write_all(&[0x2C, 0, 0, 0, 0])?;
        self.out.write_all(&self.width.to_le_bytes())?;
        self.out.write_all(&self.height.to_le_bytes())?;
        self.out.write_all(&[0x00])?;
        self.out.write_all(&[8])?;
        let data = lzw(&indices);
        for block in data.chunks(255) {
            self.out.write_all(&[block.len() as u8])?;
            self.out.write_all(block)?;
        }
        self.out.write_all(&[0x00])
    }

    /// Writes the trailer and returns the writer.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.write_all(&[0x3B])?;
        self.out.flush()?;
        Ok(self.out)
    }
}

/// GIF's variable-width LZW with 8-bit symbols: clear code 256, end 257, codes up to 12 bits,
/// the table cleared when full.
fn lzw(symbols: &[u8]) -> Vec<u8> {
    const CLEAR: u16 = 256;
    const END: u16 = 257;
    let mut out = Vec::with_capacity(symbols.len() / 2);
    let (mut acc, mut nbits) = (0u32, 0u32);
    let mut emit = |code: u16, width: u32, out: &mut Vec<u8>| {
        acc |= (code as u32) << nbits;
        nbits += width;
        while nbits >= 8 {
            out.push(acc as u8);
            acc >>= 8;
            nbits -= 8;
        }
    };
    // (prefix code, next symbol) → code, as a flat table: 4096 prefixes × 256 symbols.
    let mut table = vec![0u16; 4096 * 256];
    let mut next: u16 = 258;
    let mut width = 9u32;
    emit(CLEAR, width, &mut out);
    let mut iter = symbols.iter();
    let Some(&first) = iter.next() else {
        emit(END, width, &mut out);
        if nbits > 0 {
            out.push(acc as u8);
        }
        return out;
    };
    let mut prefix = first as u16;
    for &s in iter {
        let slot = prefix as usize * 256 + s as usize;
        if table[slot] != 0 {
            prefix = table[slot];
            continue;
        }
        emit(prefix, width, &mut out);
        if next < 4096 {
            table[slot] = next;
            next += 1;
            // The decoder widens one code later than the encoder adds it.
            if next > (1 << width) && width < 12 {
                width += 1;
            }
        } else {
            emit(CLEAR, width, &mut out);
            table.iter_mut().for_each(|c| *c = 0);
            next = 258;
            width = 9;
        }
        prefix = s as u16;
    }
    emit(prefix, width, &mut out);
    emit(END, width, &mut out);
    if nbits > 0 {
        out.push(acc as u8);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A reference LZW decoder (GIF's, written separately from the encoder) recovers the indices.
    fn unlzw(data: &[u8]) -> Vec<u8> {
        let (mut acc, mut nbits, mut pos) = (0u32, 0u32, 0usize);
        let mut width = 9u32;
        let mut dict: Vec<Vec<u8>> = Vec::new();
        let reset = |d: &mut Vec<Vec<u8>>| {
            d.clear();
            d.extend((0..256u16).map(|i| vec![i as u8]));
            d.push(Vec::new());
            d.push(Vec::new());
        };
        reset(&mut dict);
        let mut out = Vec::new();
        let mut prev: Option<Vec<u8>> = None;
        loop {
            while nbits < width {
                acc |= (data[pos] as u32) << nbits;
                pos += 1;
                nbits += 8;
            }
            let code = (acc & ((1 << width) - 1)) as usize;
            acc >>= width;
            nbits -= width;
            if code == 256 {
                reset(&mut dict);
                width = 9;
                prev = None;
                continue;
            }
            if code == 257 {
                return out;
            }
            let entry = if code < dict.len() {
                dict[code].clone()
            } else {
                let p = prev.clone().unwrap();
                let mut e = p.clone();
                e.push(p[0]);
                e
            };
            out.extend_from_slice(&entry);
            if let Some(p) = prev {
                let mut e = p;
                e.push(entry[0]);
                if dict.len() < 4096 {
                    dict.push(e);
                }
            }
            if dict.len() == (1 << width) && width < 12 {
                width += 1;
            }
            prev = Some(entry);
        }
    }

    #[test]
    fn lzw_round_trips_through_a_separate_decoder() {
        let mut rng = maxent_core::rng::Rng::seed(1);
        for n in [1usize, 2, 300, 5000, 70_000] {
            // Runs and noise, so the table fills and clears.
            let xs: Vec<u8> = (0..n)
                .map(|i| {
                    if i % 97 < 50 {
                        (i / 97) as u8
                    } else {
                        rng.below(256) as u8
                    }
                })
                .collect();
            assert_eq!(unlzw(&lzw(&xs)), xs, "n = {n}");
        }
    }

    #[test]
    fn a_gif_has_its_header_frames_and_trailer() {
        let mut g = GifWriter::new(Vec::new(), 4, 2, 5).unwrap();
        let red = [255u8, 0, 0].repeat(8);
        g.frame(&red).unwrap();
        g.frame(&[0u8; 24]).unwrap();
        assert!(g.frame(&[0u8; 5]).is_err());
        let bytes = g.finish().unwrap();
        assert_eq!(&bytes[..6], b"GIF89a");
        assert_eq!(u16::from_le_bytes([bytes[6], bytes[7]]), 4);
        assert_eq!(*bytes.last().unwrap(), 0x3B);
        assert!(bytes.iter().filter(|&&b| b == 0x2C).count() >= 2);
        // Pure red maps to the cube's red corner.
        let p = palette();
        let i = index(255, 0, 0) as usize;
        assert_eq!(&p[i * 3..i * 3 + 3], &[255, 0, 0]);
    }
}
