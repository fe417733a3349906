"""The HTML reports (``stereopipe.htmlreport``): written by ``process`` and ``eval``, self-contained, and
rendered by headless Chromium (Debian's ``chromium``; those tests skip with a reason where it is absent)."""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.conftest import EXAMPLE

CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser") if shutil.which(n)), None)
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="headless Chromium not installed (Debian: apt-get install chromium; "
                             "scripts/install.sh --test installs it)")

#: The header plotly.js starts with: counted to check the page holds exactly one copy.
PLOTLYJS_HEADER = re.compile(r"\*\s*plotly\.js v\d")


def run_main(*args: str | Path) -> None:
    """``stereopipe.cli.main`` in this process; fails the test on a non-zero exit."""
    from stereopipe.cli import main

    try:
        main([str(a) for a in args])
    except SystemExit as exc:
        assert not exc.code, f"stereopipe {' '.join(map(str, args))} exited with {exc.code}"


class Resources(HTMLParser):
    """Every ``src``/``href`` of the page's tags and the text of its inline scripts."""

    def __init__(self) -> None:
        super().__init__()
        self.urls: list[str] = []
        self.tags: list[str] = []
        self.scripts: list[str] = []
        self._in_script = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append(tag)
        self.urls += [v or "" for k, v in attrs if k in ("src", "href", "srcset", "data")]
        self._in_script = tag == "script"
        if self._in_script:
            self.scripts.append("")

    def handle_endtag(self, tag: str) -> None:
        if tag == "script":
            self._in_script = False

    def handle_data(self, data: str) -> None:
        if self._in_script:
            self.scripts[-1] += data


def parse(text: str) -> Resources:
    res = Resources()
    res.feed(text)
    return res


def assert_self_contained(text: str) -> Resources:
    """No tag loads anything from the network, and plotly.js (if used) is embedded exactly once."""
    res = parse(text)
    remote = [u for u in res.urls if re.match(r"\s*(https?:)?//", u, re.I)]
    assert not remote, f"remote resources: {remote[:5]}"
    assert "link" not in res.tags, "a <link> (external stylesheet)"
    assert not any(u.lower().startswith("file:") for u in res.urls)
    assert len(PLOTLYJS_HEADER.findall(text)) <= 1
    assert sum(bool(PLOTLYJS_HEADER.search(s)) for s in res.scripts) == len(PLOTLYJS_HEADER.findall(text))
    return res


def figure_ids(text: str) -> set[str]:
    return set(re.findall(r'<div id="(fig-[^"]+)" class="plotly-graph-div"', text))


def page_figures(text: str) -> dict[str, tuple[list, dict]]:
    """Each figure's (data, layout), parsed from its ``Plotly.newPlot(id, data, layout, config)`` call."""
    decoder = json.JSONDecoder()
    comma = re.compile(r"\s*,\s*")
    figs = {}
    for m in re.finditer(r"Plotly\.newPlot\(\s*", text):
        i = m.end()
        args = []
        for _ in range(4):
            value, i = decoder.raw_decode(text, i)
            args.append(value)
            if len(args) < 4:
                i = comma.match(text, i).end()
        figs[args[0]] = (args[1], args[2])
    return figs


def typed(value: dict | list, dtype: str = "<f4") -> np.ndarray:
    """A plotly.js typed array (``{"dtype", "bdata"}``) or a plain list as a numpy array."""
    if isinstance(value, dict):
        names = {"f4": "<f4", "f8": "<f8", "i4": "<i4", "i2": "<i2", "u1": "u1"}
        return np.frombuffer(base64.b64decode(value["bdata"]), dtype=names[value["dtype"]])
    return np.asarray(value, dtype=dtype)


def read_ply_vertices(path: Path) -> np.ndarray:
    """The vertex element of a binary little-endian PLY as a structured array (what stereopipe writes)."""
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode("ascii").splitlines()
    assert "format binary_little_endian 1.0" in header
    types = {"float": "<f4", "uchar": "u1", "int": "<i4"}
    fields, n, in_vertex = [], 0, False
    for line in header:
        words = line.split()
        if words[:2] == ["element", "vertex"]:
            n, in_vertex = int(words[2]), True
        elif words[:1] == ["element"]:
            in_vertex = False
        elif words[:1] == ["property"] and in_vertex:
            fields.append((words[2], types[words[1]]))
    return np.frombuffer(raw, dtype=np.dtype(fields), count=n, offset=end)


def render(page: Path, out: Path, size: tuple[int, int] = (1400, 2400)) -> tuple[str, np.ndarray]:
    """Render ``page`` in headless Chromium with DNS disabled (nothing remote can load): the DOM after
    the scripts ran, and the screenshot (H x W x 3 BGR)."""
    assert CHROMIUM is not None
    shot = out / f"{page.stem}.png"
    cmd = [
        CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--disable-extensions", "--hide-scrollbars",
        "--host-resolver-rules=MAP * ~NOTFOUND", f"--user-data-dir={out / 'chromium-profile'}",
        "--virtual-time-budget=8000", f"--window-size={size[0]},{size[1]}", f"--screenshot={shot}",
        "--dump-dom", page.resolve().as_uri(),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr[-2000:]
    image = cv2.imread(str(shot))
    assert image is not None, f"no screenshot: {res.stderr[-2000:]}"
    return res.stdout, image


def rendered_text(dom: str) -> str:
    """The rendered DOM without its scripts (plotly.js holds its own error messages as strings)."""
    return re.sub(r"<script\b.*?</script>", "", dom, flags=re.S | re.I)


def drawn_figures(dom: str) -> set[str]:
    """Ids of the figure divs plotly drew into (it marks them ``js-plotly-plot``)."""
    return set(re.findall(r'<div id="(fig-[^"]+)" class="[^"]*\bjs-plotly-plot\b', rendered_text(dom)))


def colourful_fraction(image: np.ndarray, threshold: int = 60) -> float:
    """Fraction of pixels whose channels differ by more than ``threshold`` (page chrome is grey)."""
    spread = image.max(axis=2).astype(int) - image.min(axis=2).astype(int)
    return float((spread > threshold).mean())


# ------------------------------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module")
def teddy_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``stereopipe process`` on the bundled example with SGM and its ground truth."""
    out = tmp_path_factory.mktemp("html") / "teddy"
    run_main("process", EXAMPLE / "calib.txt", EXAMPLE / "im0.png", EXAMPLE / "im1.png", "-o", out,
             "--method", "sgm", "--gt", EXAMPLE / "disp0GT.pfm")
    return out


@pytest.fixture(scope="module")
def small_teddy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The example at half size (images, and ground truth halved in size and value) for compare mode."""
    from cfpnet.data.disparity_io import read_disparity
    from stereopipe.export import write_disparity

    d = tmp_path_factory.mktemp("small")
    for name in ("im0.png", "im1.png"):
        img = cv2.imread(str(EXAMPLE / name))
        cv2.imwrite(str(d / name), cv2.resize(img, (225, 188), interpolation=cv2.INTER_AREA))
    gt = read_disparity(EXAMPLE / "disp0GT.pfm")
    write_disparity(cv2.resize(gt, (225, 188), interpolation=cv2.INTER_NEAREST) * (225 / 450), d / "gt.pfm")
    shutil.copy(EXAMPLE / "calib.txt", d / "calib.txt")
    return d


# ------------------------------------------------------------------------------------------ process


def test_process_writes_a_self_contained_report(teddy_out: Path) -> None:
    page = teddy_out / "report.html"
    assert page.is_file()
    text = page.read_text(encoding="utf-8")
    assert_self_contained(text)
    assert len(PLOTLYJS_HEADER.findall(text)) == 1, "plotly.js must be embedded exactly once"
    assert '<script src=' not in text, "a single pair's page embeds plotly.js"
    figs = page_figures(text)
    assert set(figs) == figure_ids(text)
    # photographs are JPEG (the rectified pair, the grey image under the filled-hole mask); maps whose
    # colours mean something stay PNG (lossless), the mask as a transparent layer over its photograph
    assert figs["fig-rectified"][0][0]["source"].startswith("data:image/jpeg;base64,")
    for fid in ("fig-disparity", "fig-depth", "fig-confidence", "fig-gt", "fig-error-0"):
        assert figs[fid][0][0]["source"].startswith("data:image/png;base64,"), fid
    base, mask = figs["fig-filled"][0][:2]
    assert base["source"].startswith("data:image/jpeg;base64,")
    assert mask["source"].startswith("data:image/png;base64,") and mask["type"] == "image"
    rgba = cv2.imdecode(np.frombuffer(base64.b64decode(mask["source"].split(",", 1)[1]), np.uint8),
                        cv2.IMREAD_UNCHANGED)
    assert rgba.shape[2] == 4 and 0 < (rgba[..., 3] > 0).mean() < 1
    # plotly's default template styles the 2-D figures, as go.Figure would
    assert figs["fig-hist-disp"][1]["template"]["layout"]["plot_bgcolor"] == "#E5ECF6"
    # the histogram's counts add up to the finite pixels in the 0.1-99.9 percentile range
    assert typed(figs["fig-hist-disp"][0][0]["y"]).sum() > 0
    ids = figure_ids(text)
    for fid in ("fig-rectified", "fig-disparity", "fig-depth", "fig-confidence", "fig-filled", "fig-gt",
                "fig-error-0", "fig-hist-disp", "fig-hist-depth", "fig-timings", "fig-cloud"):
        assert fid in ids, f"{fid} missing from the report"
    # colour bars in px and metres, the metrics table, the error legend
    assert '"colorbar":{"thickness":14,"title":{"text":"px"}}' in text
    assert '"colorbar":{"thickness":14,"title":{"text":"m"}}' in text
    assert "EPE (px)" in text and "bad-2 (%)" in text and "no ground truth" in text
    # the cloud is subsampled to at most MAX_CLOUD_POINTS
    from stereopipe.htmlreport.figures import MAX_CLOUD_POINTS

    n = int(re.search(r"([\d,]+) of ([\d,]+) points", text).group(1).replace(",", ""))
    assert 0 < n <= MAX_CLOUD_POINTS


def test_report_of_a_single_frame_lists_its_files(teddy_out: Path) -> None:
    text = (teddy_out / "report.html").read_text(encoding="utf-8")
    for name in ("disparity.pfm", "depth.npy", "cloud.ply", "report.json"):
        assert f'href="{name}"' in text


def test_cloud_view_shows_the_clouds_own_colours(teddy_out: Path) -> None:
    """The 3-D view's points are points of cloud.ply with that point's uint8 colour (not rescaled)."""
    data, _ = page_figures((teddy_out / "report.html").read_text(encoding="utf-8"))["fig-cloud"]
    trace = data[0]
    xyz = np.stack([typed(trace[k]) for k in "xyz"], axis=1)
    colours = trace["marker"]["color"]
    assert len(colours) == len(xyz) > 1000
    vertices = read_ply_vertices(teddy_out / "cloud.ply")
    ply_xyz = np.stack([vertices[k] for k in "xyz"], axis=1).astype("<f4")
    ply_rgb = np.stack([vertices[k] for k in ("red", "green", "blue")], axis=1)
    assert ply_rgb.dtype == np.uint8 and ply_rgb.max() > 1, "the cloud's colours are uint8 RGB"
    where = {row.tobytes(): i for i, row in enumerate(ply_xyz)}
    picks = np.linspace(0, len(xyz) - 1, 25).round().astype(int)
    for k in picks:
        i = where.get(xyz[k].astype("<f4").tobytes())
        assert i is not None, f"point {xyz[k]} of the 3-D view is not in cloud.ply"
        r, g, b = (int(v) for v in ply_rgb[i])
        assert colours[k] == f"#{r:02x}{g:02x}{b:02x}", (k, colours[k], (r, g, b))
    assert len({c for c in colours[:2000]}) > 50, "the 3-D view's colours are not the image's"


def test_writing_reports_does_not_import_plotly(tmp_path: Path) -> None:
    """process (single pair) and eval write their pages without the plotly Python package."""
    commands = [
        ["process", EXAMPLE / "calib.txt", EXAMPLE / "im0.png", EXAMPLE / "im1.png", "-o", tmp_path / "p",
         "--method", "sgm", "--gt", EXAMPLE / "disp0GT.pfm"],
        ["eval", "--method", "sgm", "-o", tmp_path / "e", EXAMPLE],
    ]
    code = ("import json, sys\nfrom stereopipe.cli import main\n"
            "for args in json.loads(sys.argv[1]):\n"
            "    try:\n        main(args)\n    except SystemExit as exc:\n        assert not exc.code, args\n"
            "print(json.dumps(sorted(sys.modules)), file=sys.stderr)\n")
    res = subprocess.run([sys.executable, "-c", code, json.dumps([[str(a) for a in c] for c in commands])],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    modules = json.loads(res.stderr.strip().splitlines()[-1])
    assert "stereopipe.htmlreport" in modules
    assert not [m for m in modules if m.split(".")[0] == "plotly"], "writing a report imported plotly"
    assert (tmp_path / "p" / "report.html").is_file() and (tmp_path / "e" / "report.html").is_file()


def test_bundled_plotly_js_reads_typed_arrays() -> None:
    """The cloud and histograms use plotly.js typed arrays ({"dtype", "bdata"}), read since plotly.js 2.28."""
    from stereopipe.htmlreport.page import plotly_js

    head = plotly_js()[:400].decode("ascii", "replace")
    major, minor = map(int, re.search(r"plotly\.js v(\d+)\.(\d+)", head).groups())
    assert (major, minor) >= (2, 28), head


@pytest.mark.slow
@needs_chromium
def test_report_renders_in_headless_chromium(teddy_out: Path, tmp_path: Path) -> None:
    text = (teddy_out / "report.html").read_text(encoding="utf-8")
    dom, shot = render(teddy_out / "report.html", tmp_path)
    shown = rendered_text(dom)
    assert drawn_figures(dom) == figure_ids(text), "plotly did not draw every figure"
    assert "WebGL is not supported" not in shown
    cloud = shown[shown.index('id="fig-cloud"'):]
    assert "gl-container" in cloud[:20000] and "<canvas" in cloud[:20000], "the 3-D view made no WebGL canvas"
    assert shot.std() > 20, "the page rendered blank"
    assert colourful_fraction(shot) > 0.05, "no images on the rendered page"

    # the 3-D view alone (the other sections hidden): the WebGL canvas holds the coloured cloud
    alone = tmp_path / "cloud_only.html"
    alone.write_text(text.replace("</head>", "<style>section:not(#cloud) { display: none; }</style></head>", 1),
                     encoding="utf-8")
    _, shot = render(alone, tmp_path, size=(1200, 900))
    plot = shot[150:800, 40:1160]
    assert plot.std() > 10, "the 3-D view is blank"
    assert colourful_fraction(plot) > 0.01, "the 3-D view shows no coloured points"


# ---------------------------------------------------------------------------------------- compare


@pytest.mark.slow
def test_compare_report_shows_both_matchers_and_their_agreement(small_teddy: Path, tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    run_main("process", small_teddy / "calib.txt", small_teddy / "im0.png", small_teddy / "im1.png", "-o", out,
             "--method", "compare", "--rescale-calibration", "--gt", small_teddy / "gt.pfm")
    text = (out / "report.html").read_text(encoding="utf-8")
    assert_self_contained(text)
    assert len(PLOTLYJS_HEADER.findall(text)) == 1
    ids = figure_ids(text)
    assert {"fig-compare-sgm", "fig-compare-cfpnet", "fig-agreement", "fig-error-0", "fig-error-1"} <= ids
    table = text[text.index("EPE (px)"):]
    table = table[:table.index("</table>")]
    assert "<td class=\"text\">sgm</td>" in table and "<td class=\"text\">cfpnet</td>" in table
    if CHROMIUM is not None:
        dom, shot = render(out / "report.html", tmp_path)
        assert drawn_figures(dom) == ids
        assert shot.std() > 20


# ---------------------------------------------------------------------------------------- sequence


def test_sequence_writes_an_index_linking_each_frame(small_teddy: Path, tmp_path: Path) -> None:
    left, right = tmp_path / "left", tmp_path / "right"
    left.mkdir()
    right.mkdir()
    for k in ("a", "b"):
        shutil.copy(small_teddy / "im0.png", left / f"{k}.png")
        shutil.copy(small_teddy / "im1.png", right / f"{k}.png")
    out = tmp_path / "seq"
    run_main("process", small_teddy / "calib.txt", left, right, "-o", out, "--method", "sgm",
             "--rescale-calibration")
    text = (out / "index.html").read_text(encoding="utf-8")
    res = assert_self_contained(text)
    assert "script" not in res.tags  # a plain table
    links = [u for u in res.urls if u.endswith("report.html")]
    assert links == ["a/report.html", "b/report.html"]
    from stereopipe.htmlreport.page import plotly_js

    # one plotly.js at the sequence's root, which each frame's page loads by a relative URL (offline)
    assert (out / "plotly.min.js").read_bytes() == plotly_js()
    for link in links:
        page = out / link
        assert page.is_file()
        text = page.read_text(encoding="utf-8")
        res = assert_self_contained(text)
        assert not PLOTLYJS_HEADER.findall(text), "a frame's page embeds plotly.js again"
        assert [u for u in res.urls if u.endswith(".js")] == ["../plotly.min.js"]
        assert figure_ids(text) >= {"fig-rectified", "fig-disparity", "fig-cloud"}
        assert page.stat().st_size < 2_500_000
    if CHROMIUM is not None:
        dom, shot = render(out / "a" / "report.html", tmp_path)
        text = (out / "a" / "report.html").read_text(encoding="utf-8")
        assert drawn_figures(dom) == figure_ids(text), "plotly.js was not loaded from ../plotly.min.js"
        assert shot.std() > 20


# ---------------------------------------------------------------------------------------- eval


def test_eval_writes_its_report(tmp_path: Path) -> None:
    out = tmp_path / "ev"
    run_main("eval", "--method", "sgm", "-o", out, EXAMPLE)
    text = (out / "report.html").read_text(encoding="utf-8")
    res = assert_self_contained(text)
    assert len(PLOTLYJS_HEADER.findall(text)) == 1
    thumbs = [u for u in res.urls if u.startswith("data:image/png;base64,")]
    assert len(thumbs) == 1, "one error map per scene"
    full = [u for u in res.urls if u.startswith("error_maps/")]
    assert full and all((out / u).is_file() for u in full)
    assert "Means" in text and "bad-2 %" in text
    if CHROMIUM is not None:
        dom, shot = render(out / "report.html", tmp_path)
        assert drawn_figures(dom) == figure_ids(text) == {"fig-bad2"}
        assert shot.std() > 20


def test_help_does_not_import_plotly() -> None:
    import json
    import sys

    code = ("import json, sys\nfrom stereopipe.cli import main\ntry:\n    main(['--help'])\n"
            "except SystemExit:\n    pass\nprint(json.dumps(sorted(sys.modules)), file=sys.stderr)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    modules = json.loads(res.stderr.strip().splitlines()[-1])
    assert not [m for m in modules if m.split(".")[0] == "plotly" or m.startswith("stereopipe.htmlreport")]


# ---------------------------------------------------------------------------------------- parts


def test_epipolar_lines_follow_the_baseline() -> None:
    from stereopipe.htmlreport.frame import epipolar_pair

    left = np.zeros((60, 80, 3), np.uint8)
    pair = epipolar_pair(left, left, vertical=False, lines=4)
    assert pair.shape == (60, 160, 3)
    drawn_rows = np.flatnonzero(pair.any(axis=2).all(axis=1))
    assert len(drawn_rows) == 4  # full-width rows across both images
    pair = epipolar_pair(left, left, vertical=True, lines=4)
    assert pair.shape == (120, 80, 3)
    assert len(np.flatnonzero(pair.any(axis=2).all(axis=0))) == 4  # full-height columns


def test_filled_layers_flatten_to_the_filled_image() -> None:
    from stereopipe.htmlreport.frame import FILLED_COLOUR, NO_DISPARITY_COLOUR, filled_image, filled_layers

    left = np.full((2, 3, 3), 100, np.uint8)
    d = np.array([[1.0, 2.0, np.nan], [1.0, 1.0, 1.0]], np.float32)
    filled = np.array([[False, True, False], [False, False, False]])
    base, mask = filled_layers(left, d, filled)
    assert base.shape == (2, 3, 3) and mask.shape == (2, 3, 4)
    assert mask[..., 3].tolist() == [[0, 255, 255], [0, 0, 0]]
    flat = filled_image(left, d, filled)
    assert tuple(flat[0, 1]) == FILLED_COLOUR and tuple(flat[0, 2]) == NO_DISPARITY_COLOUR
    assert (flat[1] == base[1]).all() and (flat[0, 0] == base[0, 0]).all()


def test_colour_scale_gives_the_preview_colours() -> None:
    """The report's table look-up colours are exactly :func:`stereopipe.preview.colorize`'s."""
    from stereopipe.htmlreport.figures import ColourScale
    from stereopipe.preview import colorize

    rng = np.random.default_rng(3)
    v = (rng.random((60, 80)) * 50 - 5).astype(np.float32)
    v[rng.random(v.shape) < 0.2] = np.nan
    v[0, :2] = np.inf, -np.inf
    for cmap in ("turbo", "viridis", "magma"):
        for scale in (ColourScale.of(v, "px", cmap), ColourScale.of(v, "px", cmap, zero=True),
                      ColourScale(0.0, 1.0, "", cmap)):
            with np.errstate(all="ignore"):
                expected = colorize(v, scale.vmin, scale.vmax, cmap)
            assert (scale.colorize(v) == expected).all(), (cmap, scale)


def test_filled_mask_is_the_finite_pixels_without_confidence() -> None:
    from stereopipe.htmlreport.frame import filled_mask

    d = np.array([[1.0, 2.0, np.nan]], np.float32)
    c = np.array([[0.9, 0.0, 0.0]], np.float32)
    assert filled_mask(d, c, filled_fraction=1 / 3).tolist() == [[False, True, False]]
    assert not filled_mask(d, c, filled_fraction=0.0).any()  # nothing was filled: confidence 0 is a weak match
