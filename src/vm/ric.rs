//! RIC pictures as `c_cmd_drawing.inc` cCmdWrapDrawPicture draws them (DrawGraphic, NXC's
//! `GraphicOut`): the file is a run of operations, each a UWORD OpSize (the bytes after it) and
//! a UWORD OpCode, then its fields, little-endian: DESCRIPTION (ignored), SPRITE and VARMAP
//! (kept by their address, 1..=10), COPYBITS (a sprite's rectangle onto the screen), PIXEL,
//! LINE, RECTANGLE and NUMBOX. A field with any of its top four bits set is a parameter
//! (`cCmdResolveValue`): its low four bits pick one of the program's variables, bits 8..=11 a
//! VARMAP that maps it piecewise linearly. Positions are offset by the call's location.
//!
//! The firmware's end of the run is an error: the loop stops only when fewer than four bytes
//! are left, with ERR_FILE, so a picture drawn whole still answers ERR_FILE (−3); an odd size
//! or an unknown operation (CIRCLE among them, which the switch has no case for) stops it
//! with ERR_FILE too. Where the firmware reads past the file or the program's variables (an
//! operation longer than what is left, a variable index past the array, a map longer than its
//! operation) it reads whatever memory follows; nxtbal reads 0 there and stops at the file's
//! end. A VARMAP with one point maps a value above it to an uninitialised local: nxtbal
//! answers that point's range. A field with a top bit set is a parameter, so a negative
//! literal is one too (as on the brick). The firmware opens the file with OPENREADLINEAR, which
//! needs a linear file; nxtbal draws any file of that name on the flash.

use super::display::Screen;

/// `c_cmd.iom` ERR_FILE: malformed file contents.
pub const ERR_FILE: i8 = -3;
/// IMG_MAX_DATA: sprite and map addresses are 1..=10.
const MAX_DATA: usize = 11;

/// A UWORD of the file at `at`, 0 past its end.
fn word(file: &[u8], at: usize) -> u16 {
    match (file.get(at), file.get(at + 1)) {
        (Some(&lo), Some(&hi)) => u16::from_le_bytes([lo, hi]),
        _ => 0,
    }
}

/// An SWORD field.
fn sword(file: &[u8], at: usize) -> i16 {
    word(file, at) as i16
}

/// The operations kept by address while a picture is drawn (`gpImgData`): where each starts.
struct Picture<'a> {
    file: &'a [u8],
    data: [Option<usize>; MAX_DATA],
    vars: &'a [i32],
}

impl Picture<'_> {
    /// `cCmdResolveValue`.
    fn resolve(&self, v: i16) -> i32 {
        if v as u16 & 0xF000 == 0 {
            return i32::from(v);
        }
        let arg = self
            .vars
            .get(usize::from(v as u16 & 0x000F))
            .copied()
            .unwrap_or(0);
        let Some(map) = self.kept(i32::from((v as u16 & 0x0F00) >> 8)) else {
            return arg;
        };
        // IMG_OP_VARMAP: MapCount at 6, then (Domain, Range) UWORD pairs from 8.
        let count = i32::from(word(self.file, map + 6));
        let point = |i: i32| {
            let at = map + 8 + 4 * i as usize;
            (
                i32::from(word(self.file, at)),
                i32::from(word(self.file, at + 2)),
            )
        };
        let (mut d_prev, mut r_prev) = point(0);
        if arg <= d_prev {
            return r_prev;
        }
        for i in 1..count {
            let (d, r) = point(i);
            if arg < d {
                let spread = arg.wrapping_sub(d_prev).wrapping_mul(r - r_prev);
                return r_prev.wrapping_add(spread / (d - d_prev));
            }
            (d_prev, r_prev) = (d, r);
        }
        r_prev
    }

    /// The operation kept at `addr` (`cCmdGetIMGData`), if any.
    fn kept(&self, addr: i32) -> Option<usize> {
        usize::try_from(addr)
            .ok()
            .filter(|&a| a < MAX_DATA)
            .and_then(|a| self.data[a])
    }
}

/// Draws the picture `file` at `at` (the call's location) with the program's `vars`: the
/// status cCmdWrapDrawPicture answers (ERR_FILE, see the module documentation).
pub fn draw(screen: &mut Screen, file: &[u8], at: (i16, i16), vars: &[i32]) -> i8 {
    let mut p = Picture {
        file,
        data: [None; MAX_DATA],
        vars,
    };
    let (px, py) = (i32::from(at.0), i32::from(at.1));
    let mut pos = 0;
    while file.len() - pos >= 4 {
        let size = usize::from(word(file, pos)) + 2;
        if size % 2 == 1 {
            break;
        }
        let f = |off: usize| sword(file, pos + off);
        match word(file, pos + 2) {
            0 => {}
            // SPRITE, VARMAP: kept at DataAddr (cCmdSetIMGData takes 1..=10).
            1 | 2 if size >= 12 => {
                let addr = usize::from(word(file, pos + 4));
                if (1..MAX_DATA).contains(&addr) {
                    p.data[addr] = Some(pos);
                }
            }
            3 if size >= 20 => {
                let sprite = p.kept(p.resolve(f(6))).filter(|&s| word(file, s + 2) == 1);
                if let Some(s) = sprite {
                    let rows = i32::from(word(file, s + 6));
                    let row_bytes = i32::from(word(file, s + 8));
                    let bit = |sx: i32, sy: i32| {
                        // In i64: a file's rows × row bytes can pass i32.
                        let row = i64::from(rows) - 1 - i64::from(sy);
                        let at = row * i64::from(row_bytes) + i64::from(sx >> 3);
                        usize::try_from(at)
                            .ok()
                            .and_then(|a| file.get(s + 10 + a))
                            .is_some_and(|b| b & (0x80 >> (sx & 7)) != 0)
                    };
                    screen.copy_bits(
                        (
                            p.resolve(f(16)).wrapping_add(px),
                            p.resolve(f(18)).wrapping_add(py),
                        ),
                        (p.resolve(f(8)), p.resolve(f(10))),
                        (p.resolve(f(12)), p.resolve(f(14))),
                        bit,
                    );
                }
            }
            4 if size >= 12 => screen.set_pixel(
                p.resolve(f(6)).wrapping_add(px),
                p.resolve(f(8)).wrapping_add(py),
            ),
            5 if size >= 14 => screen.line(
                p.resolve(f(6)).wrapping_add(px),
                p.resolve(f(8)).wrapping_add(py),
                p.resolve(f(10)).wrapping_add(px),
                p.resolve(f(12)).wrapping_add(py),
            ),
            // The firmware checks sizeof(IMG_OP_LINE), 14, as IMG_OP_RECT's is.
            6 if size >= 14 => screen.rect(
                i32::from((p.resolve(f(6)).wrapping_add(px)) as i16),
                i32::from((p.resolve(f(8)).wrapping_add(py)) as i16),
                i32::from(p.resolve(f(10)) as i16),
                i32::from(p.resolve(f(12)) as i16),
            ),
            8 if size >= 12 => {
                let text = p.resolve(f(10)).to_string();
                screen.text(
                    (p.resolve(f(6)).wrapping_add(px)) as u8,
                    (p.resolve(f(8)).wrapping_add(py)) as u8,
                    text.as_bytes(),
                );
            }
            // Too short for its fields: skipped. CIRCLE (7) and the rest: ERR_FILE.
            1..=6 | 8 => {}
            _ => break,
        }
        if size > file.len() - pos {
            break;
        }
        pos += size;
    }
    ERR_FILE
}

#[cfg(test)]
mod tests {
    use super::*;

    fn words(w: &[u16]) -> Vec<u8> {
        w.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    #[test]
    fn a_circle_or_an_odd_size_stops_the_picture() {
        // cCmdWrapDrawPicture's switch has no IMG_CIRCLE_ID (7): default, ERR_FILE, and the
        // PIXEL after it is never drawn.
        let mut ric = words(&[8, 7, 0, 50, 30, 5]);
        ric.extend(words(&[10, 4, 0, 1, 1, 0]));
        let mut s = Screen::default();
        assert_eq!(draw(&mut s, &ric, (0, 0), &[]), ERR_FILE);
        assert_eq!(s.lit(), 0);
        // OpSize 9 (+ 2 = 11, odd): ERR_FILE before anything.
        let ric = [words(&[9, 4, 0, 1, 1, 0]), vec![0]].concat();
        assert_eq!(draw(&mut s, &ric, (0, 0), &[]), ERR_FILE);
        assert_eq!(s.lit(), 0);
    }

    #[test]
    fn copy_bits_clips_at_the_left_edge_moving_the_source() {
        // cCmdCopyBitMapBits: dst_x -2 (the call's location) trims 2 from the left, src_x +=
        // 2: a one-row sprite 0b1010_0000 leaves only its third pixel, at x 0.
        let mut ric = words(&[10, 1, 1, 1, 2]);
        ric.extend([0xA0, 0x00]);
        ric.extend(words(&[18, 3, 0, 1, 0, 0, 8, 1, 0, 0]));
        let mut s = Screen::default();
        draw(&mut s, &ric, (-2, 0), &[]);
        assert_eq!(s.lit(), 1);
        assert!(s.pixel(0, 0));
        // A field with a top bit set is a parameter (IMG_SYMB_USEARGS), so a negative literal
        // is one: 0xFFFE is variable 14 through map 15, which IMG_MAX_DATA leaves unmapped.
        let mut ric = words(&[10, 1, 1, 1, 2]);
        ric.extend([0xA0, 0x00]);
        ric.extend(words(&[18, 3, 0, 1, 0, 0, 8, 1, 0xFFFE, 0]));
        let mut s = Screen::default();
        let mut vars = [0; 15];
        vars[14] = 50;
        draw(&mut s, &ric, (0, 0), &vars);
        assert!(s.pixel(50, 0) && s.pixel(52, 0));
        assert_eq!(s.lit(), 2);
    }

    #[test]
    fn a_huge_sprite_header_or_an_extreme_variable_draws_nothing_and_does_not_panic() {
        // A sprite that claims 65535 rows of 65535 bytes (the product passes i32) with two
        // bytes behind it: the bits past the file read as unlit.
        let mut ric = words(&[10, 1, 1, 0xFFFF, 0xFFFF]);
        ric.extend([0x00, 0x00]);
        ric.extend(words(&[18, 3, 0, 1, 0, 0, 8, 1, 0, 0]));
        // A pixel at variable 0 (0xF000: map 0, which is never kept), i32::MAX, drawn at x 5:
        // the sum wraps (i32::MIN + 4) and cCmdSetPixel cuts it to its low byte, 4.
        ric.extend(words(&[10, 4, 0, 0xF000, 1, 0]));
        let mut s = Screen::default();
        assert_eq!(draw(&mut s, &ric, (5, 0), &[i32::MAX]), ERR_FILE);
        assert_eq!(s.lit(), 1);
        assert!(s.pixel(4, 1));
    }

    #[test]
    fn fields_at_the_ends_of_the_range_wrap_and_do_not_panic() {
        // cCmdWrapDrawPicture adds the call's location to each resolved SLONG: at the ends of
        // the range the sums wrap (the ARM build's arithmetic). Variables (0xF000 | v: map 0,
        // never kept): 0 = i32::MAX, 1 = i32::MAX - 2, 2 = i32::MIN, 3 = 0.
        let vars = [i32::MAX, i32::MAX - 2, i32::MIN, 0];
        let v = |i: u16| 0xF000 | i;
        let mut ric = words(&[10, 1, 1, 1, 2]);
        ric.extend([0xFF, 0xFF]);
        // COPYBITS of a huge source rectangle to a huge destination.
        ric.extend(words(&[18, 3, 0, 1, v(2), v(2), v(0), v(0), v(0), v(1)]));
        // A short LINE whose ends pass i32::MAX once the location is added.
        ric.extend(words(&[12, 5, 0, v(1), v(3), v(0), v(3)]));
        // A RECT cut to SWORD, a NUMBOX of i32::MIN, a PIXEL at i32::MAX.
        ric.extend(words(&[12, 6, 0, v(0), v(2), 3, 3]));
        ric.extend(words(&[10, 8, 0, v(0), v(1), v(2)]));
        ric.extend(words(&[10, 4, 0, v(0), v(0), 0]));
        let mut s = Screen::default();
        assert_eq!(draw(&mut s, &ric, (3, 3), &vars), ERR_FILE);
    }
}
