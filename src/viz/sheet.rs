//! Images made of images: contact sheets (a grid of tiles, a label under each) and strips
//! (a row of frames, a label under each).

use super::font::{GLYPH_H, draw_text, text_width};
use super::raster::Image;

/// Pixels of label space under a tile for `lines` lines of text.
fn label_height(scale: usize, lines: usize) -> usize {
    lines * (GLYPH_H * scale + 3) + 3
}

/// Pixels kept clear at each side of a label, so that the labels of neighbouring tiles
/// never run into each other.
const LABEL_MARGIN: usize = 4;

/// A label line and the scale to draw it at so that it fits `width` pixels: `scale` when it
/// fits there, else a smaller scale, else (at scale 1) its middle elided with `..` (the two
/// ends of a long grasp id are what tell ids apart).
fn fitted(line: &str, width: usize, scale: usize) -> (String, usize) {
    for s in (1..=scale).rev() {
        if text_width(line, s) <= width {
            return (line.to_string(), s);
        }
    }
    let fit = width / text_width("x", 1).max(1);
    let chars: Vec<char> = line.chars().collect();
    if fit < 4 {
        return (chars.iter().take(fit).collect(), 1);
    }
    let head = (fit - 2).div_ceil(2);
    let tail = fit - 2 - head;
    let text = chars[..head]
        .iter()
        .chain(&['.', '.'])
        .chain(&chars[chars.len() - tail..])
        .collect();
    (text, 1)
}

/// Tiles of equal size (`tiles[i].0`) in a grid `cols` wide, row by row, each with its
/// label (`tiles[i].1`: lines split at `\n`, each drawn smaller or shortened to fit the
/// tile's width, [`fitted`]) centred under it on a white band.
pub fn contact_sheet(tiles: &[(Image, String)], cols: usize) -> Image {
    let cols = cols.max(1);
    let (tw, th) = tiles.first().map_or((1, 1), |(t, _)| (t.width, t.height));
    let scale = if tw >= 240 { 2 } else { 1 };
    let lines = tiles
        .iter()
        .map(|(_, l)| l.split('\n').count())
        .max()
        .unwrap_or(1);
    let lh = label_height(scale, lines);
    let rows = tiles.len().div_ceil(cols).max(1);
    let gap = 4;
    let w = cols * tw + (cols + 1) * gap;
    let h = rows * (th + lh) + (rows + 1) * gap;
    let mut sheet = Image::filled(w, h, [255, 255, 255]);
    for (k, (tile, label)) in tiles.iter().enumerate() {
        let (c, r) = (k % cols, k / cols);
        let x = gap + c * (tw + gap);
        let y = gap + r * (th + lh + gap);
        sheet.blit(tile, x, y);
        for (i, line) in label.split('\n').enumerate() {
            let (text, s) = fitted(line, tw.saturating_sub(2 * LABEL_MARGIN), scale);
            let lx = x + (tw.saturating_sub(text_width(&text, s))) / 2;
            // A smaller line sits at the bottom of its band.
            let ly = y + th + 3 + i * (GLYPH_H * scale + 3) + GLYPH_H * (scale - s);
            draw_text(&mut sheet, lx, ly, &text, s, [20, 20, 20]);
        }
    }
    sheet
}

/// Frames side by side with their labels: a contact sheet one row high.
pub fn strip(frames: &[(Image, String)]) -> Image {
    contact_sheet(frames, frames.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_land_in_their_cells() {
        let red = Image::filled(10, 8, [255, 0, 0]);
        let blue = Image::filled(10, 8, [0, 0, 255]);
        let sheet = contact_sheet(
            &[
                (red, "1".into()),
                (blue.clone(), "2".into()),
                (blue, "3".into()),
            ],
            2,
        );
        assert_eq!(sheet.width, 2 * 10 + 3 * 4);
        assert_eq!(sheet.pixel(4, 4), [255, 0, 0]);
        assert_eq!(sheet.pixel(4 + 14, 4), [0, 0, 255]);
        let second_row = 4 + 8 + label_height(1, 1) + 4;
        assert_eq!(sheet.pixel(4, second_row + 1), [0, 0, 255]);
        assert_eq!(sheet.pixel(18, second_row + 1), [255, 255, 255]);
    }

    #[test]
    fn labels_fit_their_tiles() {
        // A 20-digit grasp id at scale 2 is 240 px: too wide for a 240 px tile with margins,
        // so it is drawn at scale 1 (120 px), whole.
        let id = "13391738161070356658";
        assert_eq!(fitted(id, 232, 2), (id.to_string(), 1));
        assert_eq!(fitted("Q1 0.1436", 232, 2), ("Q1 0.1436".to_string(), 2));
        // Too long even at scale 1: the middle goes.
        let (text, s) = fitted(id, 60, 2);
        assert_eq!((text.as_str(), s), ("1339..6658", 1));
        assert!(text_width(&text, s) <= 60);
        // Every label pixel lies within its tile's column, margins kept.
        let tile = Image::filled(240, 20, [200, 200, 200]);
        let sheet = contact_sheet(
            &[(tile.clone(), format!("{id}\nQ1 0.1")), (tile, id.into())],
            2,
        );
        let band = 4 + 20 + 1;
        for y in band..sheet.height {
            for x in [4, 4 + 240 - 1, 4 + 240 + 4] {
                assert_eq!(sheet.pixel(x, y), [255, 255, 255], "({x}, {y})");
            }
        }
    }
}
