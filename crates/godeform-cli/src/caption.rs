//! Text on pictures: panel labels and the correspondence colours' legend, drawn with the
//! 8x8 bitmap font of `font8x8` (ASCII; other characters draw as `?`).

use font8x8::{BASIC_FONTS, UnicodeFonts};
use godeform_core::render::Image;

/// Glyph cell side (pixels at scale 1).
const CELL: u32 = 8;
/// Text colour.
const INK: [u8; 3] = [30, 30, 30];
/// Background of label and legend strips.
const PAPER: [u8; 3] = [255, 255, 255];
/// Margin around text in strips (pixels).
const MARGIN: u32 = 4;

/// The pixel width of `text` at `scale`.
pub fn text_width(text: &str, scale: u32) -> u32 {
    text.chars().count() as u32 * CELL * scale
}

/// Draws `text` with its top-left corner at `(x, y)`, each glyph pixel a `scale` x `scale`
/// square; what falls outside the image is clipped.
pub fn draw_text(
    image: &mut Image<[u8; 3]>,
    x: u32,
    y: u32,
    text: &str,
    scale: u32,
    color: [u8; 3],
) {
    for (i, c) in text.chars().enumerate() {
        let glyph = BASIC_FONTS
            .get(c)
            .or_else(|| BASIC_FONTS.get('?'))
            .unwrap_or([0; 8]);
        let left = x + i as u32 * CELL * scale;
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..CELL {
                if bits >> col & 1 == 0 {
                    continue;
                }
                for dy in 0..scale {
                    for dx in 0..scale {
                        let (px, py) = (left + col * scale + dx, y + row as u32 * scale + dy);
                        if px < image.width && py < image.height {
                            image.pixels[(py * image.width + px) as usize] = color;
                        }
                    }
                }
            }
        }
    }
}

/// The largest scale (1 or 2) at which `text` fits `width` with margins.
fn fitting_scale(text: &str, width: u32) -> u32 {
    if text_width(text, 2) + 2 * MARGIN <= width {
        2
    } else {
        1
    }
}

/// Each tile with a strip above it holding its label, centred (cut to the tile's
/// width), all at the largest scale at which every label fits.
pub fn labelled(tiles: &[(&str, Image<[u8; 3]>)]) -> Vec<Image<[u8; 3]>> {
    let scale = tiles
        .iter()
        .map(|(label, tile)| fitting_scale(label, tile.width))
        .min()
        .unwrap_or(1);
    tiles
        .iter()
        .map(|(label, tile)| {
            let fits = ((tile.width.saturating_sub(2 * MARGIN)) / (CELL * scale)) as usize;
            let label: String = label.chars().take(fits).collect();
            let strip = CELL * scale + 2 * MARGIN;
            let mut out = Image::filled(tile.width, tile.height + strip, PAPER);
            let x = (tile.width.saturating_sub(text_width(&label, scale))) / 2;
            draw_text(&mut out, x, MARGIN, &label, scale, INK);
            let start = (strip * tile.width) as usize;
            out.pixels[start..].copy_from_slice(&tile.pixels);
            out
        })
        .collect()
}

/// `text` broken into lines of at most `columns` characters at spaces (a longer word
/// is cut).
fn wrapped(text: &str, columns: usize) -> Vec<String> {
    let columns = columns.max(1);
    let mut lines: Vec<String> = Vec::new();
    let mut line = String::new();
    for word in text.split_whitespace() {
        let word: String = word.chars().take(columns).collect();
        if !line.is_empty() && line.chars().count() + 1 + word.chars().count() > columns {
            lines.push(std::mem::take(&mut line));
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(&word);
    }
    if !line.is_empty() {
        lines.push(line);
    }
    lines
}

/// Swatch length of each legend axis bar (pixels).
const SWATCH: u32 = 48;

/// A `width`-wide legend strip for the correspondence colours of
/// [`crate::outputs::correspondence_colors`]: three bars, how red, green and blue grow
/// along the template's x, y and z, and a sentence saying what the colours mean.
pub fn correspondence_legend(width: u32, ramp: impl Fn(usize, f32) -> [u8; 3]) -> Image<[u8; 3]> {
    let text = "Colours: a point's place on the template (red grows with x, green with y, \
                blue with z); the same colour on template and result is the same point.";
    let lines = wrapped(text, ((width.saturating_sub(2 * MARGIN)) / CELL) as usize);
    let bar_row = CELL + 2 * MARGIN;
    let height = bar_row + lines.len() as u32 * (CELL + 2) + MARGIN;
    let mut out = Image::filled(width, height, PAPER);
    let mut x = MARGIN;
    for (axis, name) in ["x", "y", "z"].iter().enumerate() {
        draw_text(&mut out, x, MARGIN, name, 1, INK);
        x += CELL + 2;
        for i in 0..SWATCH {
            let c = ramp(axis, i as f32 / (SWATCH - 1) as f32);
            for y in MARGIN..MARGIN + CELL {
                if x + i < width {
                    out.pixels[(y * width + x + i) as usize] = c;
                }
            }
        }
        x += SWATCH + 3 * CELL;
    }
    for (i, line) in lines.iter().enumerate() {
        draw_text(
            &mut out,
            MARGIN,
            bar_row + i as u32 * (CELL + 2),
            line,
            1,
            INK,
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_draws_ink_inside_its_box_only() {
        let mut image = Image::filled(64, 20, PAPER);
        draw_text(&mut image, 3, 5, "Ab", 1, INK);
        let inked: Vec<(u32, u32)> = (0..image.height)
            .flat_map(|y| (0..image.width).map(move |x| (x, y)))
            .filter(|&(x, y)| *image.get(x, y) == INK)
            .collect();
        assert!(inked.len() > 10, "{} pixels inked", inked.len());
        assert!(
            inked
                .iter()
                .all(|&(x, y)| (3..19).contains(&x) && (5..13).contains(&y))
        );
        // Scale 2 inks four times as many pixels.
        let mut big = Image::filled(64, 30, PAPER);
        draw_text(&mut big, 0, 0, "Ab", 2, INK);
        assert_eq!(
            big.pixels.iter().filter(|&&p| p == INK).count(),
            4 * inked.len()
        );
    }

    #[test]
    fn labels_fit_their_tile_and_keep_it_below() {
        let tile = Image::filled(40, 30, [9, 9, 9]);
        let out = labelled(&[("a label much longer than the tile", tile.clone())]).remove(0);
        assert_eq!(out.width, 40);
        let strip = out.height - 30;
        assert_eq!(&out.pixels[(strip * 40) as usize..], &tile.pixels[..]);
        assert!(out.pixels[..(strip * 40) as usize].contains(&INK));
    }

    #[test]
    fn wrapping_keeps_every_word_within_the_columns() {
        let text = "one two three four five six seven eight nine ten eleven";
        for columns in [6, 8, 13, 80] {
            let lines = wrapped(text, columns);
            assert!(
                lines.iter().all(|l| l.chars().count() <= columns),
                "{lines:?}"
            );
            assert_eq!(lines.join(" "), text);
        }
    }
}
