//! The display module's screen and the drawing system calls, as LEGO's 1.29 firmware draws
//! them (`c_cmd_drawing.inc`, `c_display.c`): a 100×64 one-bit buffer of 8 text lines of 100
//! bytes, each byte a column of 8 pixels with bit 0 at the top (`IOMapDisplay.Normal`).
//!
//! The system calls take their coordinates with y = 0 at the bottom of the screen and turn it
//! over (`TRANSLATE_Y`, y' = 63 − y); the display module clips what falls outside after both
//! coordinates were cut to a byte (`cCmdSetPixel` passes `(UBYTE)X`, `(UBYTE)Y` to
//! `cDisplaySetPixel`), so x = 256 draws at x = 0 and x = −1 nowhere. Text is copied whole
//! bytes at a time into one text line, clipped at the right edge (`cCmdDrawString`).
//!
//! The first drawing call of a program clears the screen whatever its options say
//! (`cCmdClearScreenIfNeeded`, `VarsCmd.DirtyDisplay`); `SetScreenMode(0)` gives the screen back
//! to the firmware's UI, erasing it (`cCmdRestoreDefaultScreen`). The UI's own "running" screen
//! and status line are not drawn: a program's screen starts blank. When a program ends, the
//! firmware restores its UI screen; [`Screen`] keeps what the program left, for `vm run
//! --screen`.

/// Width, pixels (`DISPLAY_WIDTH`).
pub const WIDTH: usize = 100;
/// Height, pixels (`DISPLAY_HEIGHT`).
pub const HEIGHT: usize = 64;
/// Text lines of 8 pixels (`TEXTLINES`).
pub const TEXT_LINES: usize = 8;

/// The font's glyph width, pixels (`Font.txt`: Graphics Width 6).
pub const GLYPH_WIDTH: usize = 6;

/// The firmware's font (`Font.txt`, 16 × 6 items of 6 × 8 pixels, from ' ' to 0x7F): one byte
/// per column, bit 0 the top row.
const FONT: [[u8; GLYPH_WIDTH]; 96] = [
    [0x00, 0x00, 0x00, 0x00, 0x00, 0x00],
    [0x00, 0x06, 0x5F, 0x06, 0x00, 0x00],
    [0x07, 0x03, 0x00, 0x07, 0x03, 0x00],
    [0x24, 0x7E, 0x24, 0x7E, 0x24, 0x00],
    [0x24, 0x2B, 0x6A, 0x12, 0x00, 0x00],
    [0x63, 0x13, 0x08, 0x64, 0x63, 0x00],
    [0x30, 0x4C, 0x52, 0x22, 0x50, 0x00],
    [0x00, 0x07, 0x03, 0x00, 0x00, 0x00],
    [0x00, 0x3E, 0x41, 0x00, 0x00, 0x00],
    [0x00, 0x41, 0x3E, 0x00, 0x00, 0x00],
    [0x08, 0x3E, 0x1C, 0x3E, 0x08, 0x00],
    [0x08, 0x08, 0x3E, 0x08, 0x08, 0x00],
    [0x80, 0x60, 0x60, 0x00, 0x00, 0x00],
    [0x08, 0x08, 0x08, 0x08, 0x08, 0x00],
    [0x00, 0x60, 0x60, 0x00, 0x00, 0x00],
    [0x20, 0x10, 0x08, 0x04, 0x02, 0x00],
    [0x3E, 0x51, 0x49, 0x45, 0x3E, 0x00],
    [0x00, 0x42, 0x7F, 0x40, 0x00, 0x00],
    [0x62, 0x51, 0x49, 0x49, 0x46, 0x00],
    [0x22, 0x49, 0x49, 0x49, 0x36, 0x00],
    [0x18, 0x14, 0x12, 0x7F, 0x10, 0x00],
    [0x2F, 0x49, 0x49, 0x49, 0x31, 0x00],
    [0x3C, 0x4A, 0x49, 0x49, 0x30, 0x00],
    [0x01, 0x71, 0x09, 0x05, 0x03, 0x00],
    [0x36, 0x49, 0x49, 0x49, 0x36, 0x00],
    [0x06, 0x49, 0x49, 0x29, 0x1E, 0x00],
    [0x00, 0x6C, 0x6C, 0x00, 0x00, 0x00],
    [0x00, 0xEC, 0x6C, 0x00, 0x00, 0x00],
    [0x08, 0x14, 0x22, 0x41, 0x00, 0x00],
    [0x24, 0x24, 0x24, 0x24, 0x24, 0x00],
    [0x00, 0x41, 0x22, 0x14, 0x08, 0x00],
    [0x02, 0x01, 0x59, 0x09, 0x06, 0x00],
    [0x3E, 0x41, 0x5D, 0x55, 0x1E, 0x00],
    [0x7E, 0x11, 0x11, 0x11, 0x7E, 0x00],
    [0x7F, 0x49, 0x49, 0x49, 0x36, 0x00],
    [0x3E, 0x41, 0x41, 0x41, 0x22, 0x00],
    [0x7F, 0x41, 0x41, 0x41, 0x3E, 0x00],
    [0x7F, 0x49, 0x49, 0x49, 0x41, 0x00],
    [0x7F, 0x09, 0x09, 0x09, 0x01, 0x00],
    [0x3E, 0x41, 0x49, 0x49, 0x7A, 0x00],
    [0x7F, 0x08, 0x08, 0x08, 0x7F, 0x00],
    [0x00, 0x41, 0x7F, 0x41, 0x00, 0x00],
    [0x30, 0x40, 0x40, 0x40, 0x3F, 0x00],
    [0x7F, 0x08, 0x14, 0x22, 0x41, 0x00],
    [0x7F, 0x40, 0x40, 0x40, 0x40, 0x00],
    [0x7F, 0x02, 0x04, 0x02, 0x7F, 0x00],
    [0x7F, 0x02, 0x04, 0x08, 0x7F, 0x00],
    [0x3E, 0x41, 0x41, 0x41, 0x3E, 0x00],
    [0x7F, 0x09, 0x09, 0x09, 0x06, 0x00],
    [0x3E, 0x41, 0x51, 0x21, 0x5E, 0x00],
    [0x7F, 0x09, 0x09, 0x19, 0x66, 0x00],
    [0x26, 0x49, 0x49, 0x49, 0x32, 0x00],
    [0x01, 0x01, 0x7F, 0x01, 0x01, 0x00],
    [0x3F, 0x40, 0x40, 0x40, 0x3F, 0x00],
    [0x1F, 0x20, 0x40, 0x20, 0x1F, 0x00],
    [0x3F, 0x40, 0x3C, 0x40, 0x3F, 0x00],
    [0x63, 0x14, 0x08, 0x14, 0x63, 0x00],
    [0x07, 0x08, 0x70, 0x08, 0x07, 0x00],
    [0x71, 0x49, 0x45, 0x43, 0x00, 0x00],
    [0x00, 0x7F, 0x41, 0x41, 0x00, 0x00],
    [0x02, 0x04, 0x08, 0x10, 0x20, 0x00],
    [0x00, 0x41, 0x41, 0x7F, 0x00, 0x00],
    [0x04, 0x02, 0x01, 0x02, 0x04, 0x00],
    [0x80, 0x80, 0x80, 0x80, 0x80, 0x00],
    [0x00, 0x02, 0x05, 0x02, 0x00, 0x00],
    [0x20, 0x54, 0x54, 0x54, 0x78, 0x00],
    [0x7F, 0x44, 0x44, 0x44, 0x38, 0x00],
    [0x38, 0x44, 0x44, 0x44, 0x28, 0x00],
    [0x38, 0x44, 0x44, 0x44, 0x7F, 0x00],
    [0x38, 0x54, 0x54, 0x54, 0x08, 0x00],
    [0x08, 0x7E, 0x09, 0x09, 0x00, 0x00],
    [0x18, 0x24, 0xA4, 0xA4, 0xFC, 0x00],
    [0x7F, 0x04, 0x04, 0x78, 0x00, 0x00],
    [0x00, 0x00, 0x7D, 0x40, 0x00, 0x00],
    [0x40, 0x80, 0x84, 0x7D, 0x00, 0x00],
    [0x7F, 0x10, 0x28, 0x44, 0x00, 0x00],
    [0x00, 0x00, 0x7F, 0x40, 0x00, 0x00],
    [0x7C, 0x04, 0x18, 0x04, 0x78, 0x00],
    [0x7C, 0x04, 0x04, 0x78, 0x00, 0x00],
    [0x38, 0x44, 0x44, 0x44, 0x38, 0x00],
    [0xFC, 0x44, 0x44, 0x44, 0x38, 0x00],
    [0x38, 0x44, 0x44, 0x44, 0xFC, 0x00],
    [0x44, 0x78, 0x44, 0x04, 0x08, 0x00],
    [0x08, 0x54, 0x54, 0x54, 0x20, 0x00],
    [0x04, 0x3E, 0x44, 0x24, 0x00, 0x00],
    [0x3C, 0x40, 0x20, 0x7C, 0x00, 0x00],
    [0x1C, 0x20, 0x40, 0x20, 0x1C, 0x00],
    [0x3C, 0x60, 0x30, 0x60, 0x3C, 0x00],
    [0x6C, 0x10, 0x10, 0x6C, 0x00, 0x00],
    [0x9C, 0xA0, 0x60, 0x3C, 0x00, 0x00],
    [0x64, 0x54, 0x54, 0x4C, 0x00, 0x00],
    [0x08, 0x3E, 0x41, 0x41, 0x00, 0x00],
    [0x00, 0x00, 0x77, 0x00, 0x00, 0x00],
    [0x00, 0x41, 0x41, 0x3E, 0x08, 0x00],
    [0x02, 0x01, 0x02, 0x01, 0x00, 0x00],
    [0x10, 0x20, 0x40, 0x38, 0x07, 0x00],
];

/// `DRAW_OPT_CLEAR_MODE`: the options' bits that ask for the screen to be cleared first.
pub const CLEAR_MODE_BITS: u32 = 0x0003;

/// The screen buffer and whether the running program has drawn on it yet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Screen {
    /// `IOMapDisplay.Normal`: line-major, byte `line * 100 + x`, bit `y % 8` (y from the top).
    bytes: [u8; WIDTH * TEXT_LINES],
    /// `VarsCmd.DirtyDisplay`: the program has drawn since it started or gave the screen back.
    dirty: bool,
}

impl Default for Screen {
    fn default() -> Self {
        Screen {
            bytes: [0; WIDTH * TEXT_LINES],
            dirty: false,
        }
    }
}

impl Screen {
    /// The pixel at (x, y), y = 0 at the bottom as programs count it; outside the screen,
    /// false.
    pub fn pixel(&self, x: usize, y: usize) -> bool {
        if x >= WIDTH || y >= HEIGHT {
            return false;
        }
        let row = HEIGHT - 1 - y;
        self.bytes[(row / 8) * WIDTH + x] & (1 << (row % 8)) != 0
    }

    /// How many pixels are set.
    pub fn lit(&self) -> u32 {
        self.bytes.iter().map(|b| b.count_ones()).sum()
    }

    /// The buffer as the display module holds it (800 bytes, see [`Screen`]).
    pub fn bytes(&self) -> &[u8] {
        &self.bytes
    }

    /// Replaces the buffer (IOMapWrite into `Display.mod`'s Normal): `bytes` as [`Screen::bytes`]
    /// gives them; a shorter slice replaces the start only.
    pub fn set_bytes(&mut self, bytes: &[u8]) {
        let n = bytes.len().min(self.bytes.len());
        self.bytes[..n].copy_from_slice(&bytes[..n]);
    }

    /// A new program starts with the screen not yet its own (`VarsCmd.DirtyDisplay = FALSE`);
    /// what is on it stays.
    pub fn release(&mut self) {
        self.dirty = false;
    }

    /// `cDisplayErase`: every pixel off.
    pub fn erase(&mut self) {
        self.bytes = [0; WIDTH * TEXT_LINES];
    }

    /// `cCmdClearScreenIfNeeded`: the first drawing call of a program clears the whole screen,
    /// any later one when its options ask for it (either of the two low bits).
    pub fn clear_if_needed(&mut self, options: u32) {
        let mut options = options;
        if !self.dirty {
            self.dirty = true;
            options = 1;
        }
        if options & CLEAR_MODE_BITS != 0 {
            self.erase();
        }
    }

    /// `cCmdWrapSetScreenMode`: mode 0 (`RESTORE_NXT_SCREEN`, the low byte of the argument)
    /// gives the screen back to the UI, erasing it if the program had drawn; others do
    /// nothing.
    pub fn set_mode(&mut self, mode: u32) {
        if mode as u8 == 0 && self.dirty {
            self.dirty = false;
            self.erase();
        }
    }

    /// `cDisplaySetPixel` on buffer coordinates (y from the top), both already bytes.
    fn set_raw(&mut self, x: u8, row: u8) {
        let (x, row) = (usize::from(x), usize::from(row));
        if x < WIDTH && row < HEIGHT {
            self.bytes[(row / 8) * WIDTH + x] |= 1 << (row % 8);
        }
    }

    /// `cCmdSetPixel`: turns y over, cuts both coordinates to a byte, clips.
    pub fn set_pixel(&mut self, x: i32, y: i32) {
        let row = (HEIGHT as i32 - 1).wrapping_sub(y);
        self.set_raw(x as u8, row as u8);
    }

    /// `cCmdCopyBitMapBits`: the rectangle of a sprite (rows top first, 8 pixels a byte, the
    /// leftmost in bit 7) whose bottom left is (`src_x`, `src_y`), `width` × `height`, copied
    /// with its bottom left at (`dst_x`, `dst_y`): set bits set pixels, clear bits clear them.
    /// The destination is clipped at the left, bottom, right and top edges, the source moved
    /// with it. `pixel(sx, sy)` reads the source, `sy` counted from the sprite's bottom row.
    pub fn copy_bits(
        &mut self,
        (mut dst_x, mut dst_y): (i32, i32),
        (mut src_x, mut src_y): (i32, i32),
        (mut width, mut height): (i32, i32),
        pixel: impl Fn(i32, i32) -> bool,
    ) {
        if dst_x < 0 {
            src_x = src_x.wrapping_sub(dst_x);
            width = width.wrapping_add(dst_x);
            dst_x = 0;
        }
        let last_x = dst_x.wrapping_add(width).min(WIDTH as i32);
        if dst_y < 0 {
            src_y = src_y.wrapping_sub(dst_y);
            height = height.wrapping_add(dst_y);
            dst_y = 0;
        }
        let last_y = dst_y.wrapping_add(height).min(HEIGHT as i32);
        // TRANSLATE_Y: rows from the top; the copy runs from the bottom row up.
        let (first_row, last_row) = (HEIGHT as i32 - 1 - dst_y, HEIGHT as i32 - 1 - last_y);
        let mut sy = src_y;
        let mut row = first_row;
        while row > last_row {
            for (i, x) in (dst_x..last_x).enumerate() {
                let (x, r) = (x as usize, row as usize);
                let bit = 1 << (r % 8);
                if pixel(src_x.wrapping_add(i as i32), sy) {
                    self.bytes[(r / 8) * WIDTH + x] |= bit;
                } else {
                    self.bytes[(r / 8) * WIDTH + x] &= !bit;
                }
            }
            sy = sy.wrapping_add(1);
            row -= 1;
        }
    }

    /// `cCmdDrawLine`: Bresenham from (x1, y1) to (x2, y2), both ends drawn, the dominant
    /// axis stepping every pixel (x when |dx| > |dy|, else y); clipping is per pixel.
    pub fn line(&mut self, x1: i32, y1: i32, x2: i32, y2: i32) {
        let sign = |v: i32| if v < 0 { -1 } else { 1 };
        let (dx, dy) = (x2.wrapping_sub(x1), y2.wrapping_sub(y1));
        let (ax, ay) = (dx.wrapping_abs() << 1, dy.wrapping_abs() << 1);
        let (sx, sy) = (sign(dx), sign(dy));
        let (mut x, mut y) = (x1, y1);
        // The two branches of cCmdDrawLine, one with the axes named major and minor.
        let x_major = ax > ay;
        let (major, minor) = if x_major { (ax, ay) } else { (ay, ax) };
        let mut d = minor.wrapping_sub(major >> 1);
        loop {
            self.set_pixel(x, y);
            if (x_major && x == x2) || (!x_major && y == y2) {
                return;
            }
            // Wrapping, as the ARM build's SLONG arithmetic does at the ends of the range.
            if d >= 0 {
                if x_major {
                    y = y.wrapping_add(sy);
                } else {
                    x = x.wrapping_add(sx);
                }
                d = d.wrapping_sub(major);
            }
            if x_major {
                x = x.wrapping_add(sx);
            } else {
                y = y.wrapping_add(sy);
            }
            d = d.wrapping_add(minor);
        }
    }

    /// `cCmdDrawRect`: the four sides of the rectangle from (left, bottom), `width` to the
    /// right and `height` up (negative: the other way), corners included.
    pub fn rect(&mut self, left: i32, bottom: i32, width: i32, height: i32) {
        let right = left.wrapping_add(width);
        let top = bottom.wrapping_add(height);
        self.line(left, top, right, top);
        self.line(right, top, right, bottom);
        self.line(right, bottom, left, bottom);
        self.line(left, bottom, left, top);
    }

    /// `cCmdWrapDrawCircle`: the firmware's midpoint circle around (cx, cy), the radius a byte,
    /// four mirrored pixels per step from (0, r) until y < 0.
    pub fn circle(&mut self, cx: i32, cy: i32, radius: u8) {
        let (mut x, mut y) = (0i32, i32::from(radius));
        let mut dp = 2 * (1 - y);
        while y >= 0 {
            let (xp, xm) = (cx.wrapping_add(x), cx.wrapping_sub(x));
            let (yp, ym) = (cy.wrapping_add(y), cy.wrapping_sub(y));
            self.set_pixel(xp, yp);
            self.set_pixel(xm, ym);
            self.set_pixel(xp, ym);
            self.set_pixel(xm, yp);
            if dp < 0 {
                let delta = 2 * dp + 2 * y - 1;
                x += 1;
                if delta > 0 {
                    y -= 1;
                    dp += 2 * x - 2 * y + 2;
                } else {
                    dp += 2 * x + 1;
                }
            } else if dp > 0 {
                let delta = 2 * dp - 2 * x - 1;
                y -= 1;
                if delta > 0 {
                    dp += 1 - 2 * y;
                } else {
                    x += 1;
                    dp += 2 * x - 2 * y + 2;
                }
            } else {
                x += 1;
                y -= 1;
                dp += 2 * x - 2 * y + 2;
            }
        }
    }

    /// `cCmdDrawString` at (x, y), both bytes (`cCmdWrapDrawText` casts them): the text goes
    /// into the text line that holds row 63 − y (rounded up to a line's top), whole glyph
    /// columns replacing what was there. A character that would reach x ≥ 100 ends the text;
    /// one the font lacks (below ' ', above 0x7F) draws nothing and moves nothing, but still
    /// counts its width against the right edge. Text stops at the first NUL.
    pub fn text(&mut self, x: u8, y: u8, text: &[u8]) {
        let row = (HEIGHT as u32 - 1).wrapping_sub(u32::from(y));
        let line = ((row & 0xF8) / 8) as usize;
        if line >= TEXT_LINES {
            return;
        }
        let mut edge = u32::from(x);
        let mut at = line * WIDTH + usize::from(x);
        for &c in text.iter().take_while(|&&c| c != 0) {
            edge += GLYPH_WIDTH as u32;
            if edge >= WIDTH as u32 {
                break;
            }
            if let Some(glyph) = (c as usize).checked_sub(32).and_then(|i| FONT.get(i)) {
                self.bytes[at..at + GLYPH_WIDTH].copy_from_slice(glyph);
                at += GLYPH_WIDTH;
            }
        }
    }

    /// The screen as rows of pixels from the top, true = dark.
    pub fn rows(&self) -> Vec<[bool; WIDTH]> {
        (0..HEIGHT)
            .map(|row| {
                let mut r = [false; WIDTH];
                for (x, p) in r.iter_mut().enumerate() {
                    *p = self.bytes[(row / 8) * WIDTH + x] & (1 << (row % 8)) != 0;
                }
                r
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_glyph_is_its_font_columns() {
        // 'A' (0x41) in Font.txt: 0x7E,0x11,0x11,0x11,0x7E,0x00.
        let mut s = Screen::default();
        s.text(0, 63, b"A");
        assert_eq!(&s.bytes()[..6], &[0x7E, 0x11, 0x11, 0x11, 0x7E, 0x00]);
    }

    #[test]
    fn pixels_wrap_as_bytes_and_clip() {
        let mut s = Screen::default();
        s.set_pixel(256, 0);
        assert!(s.pixel(0, 0));
        s.set_pixel(-1, 5);
        s.set_pixel(100, 5);
        s.set_pixel(3, 64);
        assert_eq!(s.lit(), 1);
    }
}
