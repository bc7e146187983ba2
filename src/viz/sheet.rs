//! Images made of images: contact sheets (a grid of tiles, a label under each) and strips
//! (a row of frames, a label under each).

use super::font::{GLYPH_H, draw_text, text_width};
use super::raster::Image;

/// Pixels of label space under a tile for `lines` lines of text.
fn label_height(scale: usize, lines: usize) -> usize {
    lines * (GLYPH_H * scale + 3) + 3
}

/// Tiles of equal size (`tiles[i].0`) in a grid `cols` wide, row by row, each with its
/// label (`tiles[i].1`: lines split at `\n`, each cut to the tile's width) centred under it
/// on a white band.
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
        let fit = tw / (text_width("x", scale)).max(1);
        for (i, line) in label.split('\n').enumerate() {
            let text: String = line.chars().take(fit).collect();
            let lx = x + (tw.saturating_sub(text_width(&text, scale))) / 2;
            let ly = y + th + 3 + i * (GLYPH_H * scale + 3);
            draw_text(&mut sheet, lx, ly, &text, scale, [20, 20, 20]);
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
}
