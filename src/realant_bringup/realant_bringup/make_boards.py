"""Printable ArUco marker boards for RealAnt, at true physical scale.

    make_boards --output-dir boards/ [--dpi 300] [--format png|pdf|both] [--board torso|floor|all]

Pose estimation is only as good as the agreement between the printed board
and the geometry `aruco_pose` assumes, so the sheets are drawn from the one
description of the boards in `realant_bringup.boards` (never a copy of it)
and written so that printing at 100 % reproduces that geometry exactly:

- the PNG carries its DPI in its pHYs chunk, so image viewers and print
  dialogs know its physical size;
- the PDF page is exactly the sheet's physical size, with the image embedded
  losslessly (img2pdf), so "actual size" printing needs no guessing.

Each sheet has, under the board, a centimetre scale bar and a label with the
board's name, ArUco dictionary, marker ids and sizes: after printing, check
the bar and one marker with a ruler before gluing the board on. A dashed
grey line marks where to cut; it keeps the white quiet zone ArUco needs.
"""
import argparse
import io
import math
import sys
from pathlib import Path

import img2pdf
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from realant_bringup.boards import BOARDS, BoardSpec

METRES_PER_INCH = 0.0254
# White quiet zone around the marker grid, part of the cut-out board.
BOARD_MARGIN_M = 0.01
# Blank border around everything on the sheet, outside the cut line.
PAGE_MARGIN_M = 0.005
# The label needs about this much width to stay readable on small boards.
MIN_LABEL_WIDTH_M = 0.10
LABEL_FONT_PT = 8.0
TITLE_FONT_PT = 11.0


def sheet_filename(board: BoardSpec, extension: str) -> str:
    return f'{board.name}_board.{extension}'


def label_lines(board: BoardSpec, dpi: float, scale_bar_cm: int) -> list:
    """The text printed under a board: everything needed to check and use the print."""
    ids = ', '.join(str(i) for i in board.ids)
    return [
        f'{board.dictionary}, ids {ids} (row by row from the top left)',
        f'marker {board.marker_length * 1000:.1f} mm, gap {board.marker_separation * 1000:.1f} mm, '
        f'grid {board.width * 1000:.1f} x {board.height * 1000:.1f} mm',
        f'Print at 100 % / actual size ({dpi:g} dpi), not "fit to page". Check with a ruler: '
        f'the bar is {scale_bar_cm * 10} mm and each black marker square is '
        f'{board.marker_length * 1000:.1f} mm wide.',
    ]


def _wrap(draw: ImageDraw.ImageDraw, text: str, font, max_width_px: int) -> list:
    """Greedy word wrap of `text` to lines no wider than max_width_px."""
    lines, current = [], ''
    for word in text.split():
        candidate = f'{current} {word}'.strip()
        if current and draw.textlength(candidate, font=font) > max_width_px:
            lines.append(current)
            current = word
        else:
            current = candidate
    if current:
        lines.append(current)
    return lines


def _dashed_rectangle(draw, box, dash_px, width_px, fill):
    x0, y0, x1, y1 = box
    for start in range(x0, x1, 2 * dash_px):
        end = min(start + dash_px, x1)
        draw.line([(start, y0), (end, y0)], fill=fill, width=width_px)
        draw.line([(start, y1), (end, y1)], fill=fill, width=width_px)
    for start in range(y0, y1, 2 * dash_px):
        end = min(start + dash_px, y1)
        draw.line([(x0, start), (x0, end)], fill=fill, width=width_px)
        draw.line([(x1, start), (x1, end)], fill=fill, width=width_px)


def render_sheet(board: BoardSpec, dpi: float) -> np.ndarray:
    """The whole printable sheet (board, cut line, scale bar, label) as an 8-bit grey image."""
    pixels_per_metre = dpi / METRES_PER_INCH

    def px(metres):
        return int(round(metres * pixels_per_metre))

    board_image = board.render(pixels_per_metre, BOARD_MARGIN_M)
    board_h, board_w = board_image.shape
    page_margin = px(PAGE_MARGIN_M)
    title_font = ImageFont.load_default(size=max(1.0, TITLE_FONT_PT / 72.0 * dpi))
    text_font = ImageFont.load_default(size=max(1.0, LABEL_FONT_PT / 72.0 * dpi))
    line_height = int(math.ceil(LABEL_FONT_PT / 72.0 * dpi * 1.35))
    title_height = int(math.ceil(TITLE_FONT_PT / 72.0 * dpi * 1.4))

    content_w = max(board_w, px(MIN_LABEL_WIDTH_M))
    scale_bar_cm = max(1, int(math.floor(board.width * 100 + 1e-9)))
    measure = ImageDraw.Draw(Image.new('L', (1, 1)))
    text = [line for paragraph in label_lines(board, dpi, scale_bar_cm)
            for line in _wrap(measure, paragraph, text_font, content_w)]

    bar_block_h = px(0.004) + line_height  # ticks plus the numbers under them
    gap = px(0.003)
    sheet_w = content_w + 2 * page_margin
    sheet_h = (page_margin + board_h + gap + bar_block_h + gap + title_height
               + len(text) * line_height + page_margin)
    sheet = Image.new('L', (sheet_w, sheet_h), 255)
    sheet.paste(Image.fromarray(board_image), (page_margin + (content_w - board_w) // 2, page_margin))
    draw = ImageDraw.Draw(sheet)

    # Cut line on the outer edge of the board's quiet zone.
    x0 = page_margin + (content_w - board_w) // 2
    _dashed_rectangle(draw, (x0, page_margin, x0 + board_w - 1, page_margin + board_h - 1),
                      dash_px=max(1, px(0.002)), width_px=max(1, px(0.0002)), fill=160)

    # Scale bar: whole centimetres, long ticks every cm and short ones every 5 mm.
    # Tick positions are rounded from exact metres, so they are exact to half a pixel.
    bar_left = page_margin
    bar_top = page_margin + board_h + gap
    bar_thickness = max(1, px(0.0005))
    draw.rectangle([bar_left, bar_top, bar_left + px(scale_bar_cm / 100.0), bar_top + bar_thickness - 1], fill=0)
    for half_cm in range(2 * scale_bar_cm + 1):
        x = bar_left + px(half_cm * 0.005)
        tick = px(0.004) if half_cm % 2 == 0 else px(0.0025)
        draw.line([(x, bar_top), (x, bar_top + tick)], fill=0, width=max(1, px(0.0002)))
    draw.text((bar_left, bar_top + px(0.0045)), '0', font=text_font, fill=0)
    end_label = f'{scale_bar_cm} cm'
    draw.text((bar_left + px(scale_bar_cm / 100.0) - draw.textlength(end_label, font=text_font),
               bar_top + px(0.0045)), end_label, font=text_font, fill=0)

    y = bar_top + bar_block_h + gap
    draw.text((page_margin, y), f'RealAnt {board.name} board', font=title_font, fill=0)
    y += title_height
    for line in text:
        draw.text((page_margin, y), line, font=text_font, fill=0)
        y += line_height
    return np.asarray(sheet)


def write_sheet(board: BoardSpec, output_dir: Path, dpi: float, formats: tuple) -> list:
    """Write the board's sheet as PNG and/or PDF into output_dir; return the paths written."""
    buffer = io.BytesIO()
    Image.fromarray(render_sheet(board, dpi), mode='L').save(buffer, format='PNG', dpi=(dpi, dpi))
    png_bytes = buffer.getvalue()
    written = []
    if 'png' in formats:
        path = output_dir / sheet_filename(board, 'png')
        path.write_bytes(png_bytes)
        written.append(path)
    if 'pdf' in formats:
        path = output_dir / sheet_filename(board, 'pdf')
        # img2pdf embeds the PNG losslessly; the fixed-DPI layout makes the page
        # exactly pixels / dpi inches, independent of the PNG's rounded pHYs
        # (which stores whole pixels per metre).
        layout = img2pdf.get_fixed_dpi_layout_fun((dpi, dpi))
        path.write_bytes(img2pdf.convert(png_bytes, layout_fun=layout))
        written.append(path)
    return written


def parse_args(argv):
    parser = argparse.ArgumentParser(
        prog='make_boards',
        description='Write printable RealAnt ArUco boards at true physical scale (PNG with DPI, PDF page at size).')
    parser.add_argument('--output-dir', required=True, type=Path, help='folder to write the sheets into')
    parser.add_argument('--dpi', type=float, default=300.0, help='print resolution in dots per inch (default 300)')
    parser.add_argument('--format', choices=('png', 'pdf', 'both'), default='both', help='file format (default both)')
    parser.add_argument('--board', choices=(*BOARDS, 'all'), default='all', help='which board (default all)')
    args = parser.parse_args(argv)
    if not args.dpi > 0:
        parser.error(f'--dpi must be positive, got {args.dpi:g}')
    return args


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    formats = ('png', 'pdf') if args.format == 'both' else (args.format,)
    boards = list(BOARDS.values()) if args.board == 'all' else [BOARDS[args.board]]
    args.output_dir.mkdir(parents=True, exist_ok=True)
    for board in boards:
        for path in write_sheet(board, args.output_dir, args.dpi, formats):
            print(f'wrote {path} ({board.name} board, {board.marker_length * 1000:.1f} mm markers, '
                  f'ids {board.ids[0]}-{board.ids[-1]}, {args.dpi:g} dpi)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
