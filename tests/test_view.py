"""``gpulf view``: click-to-focus, settings, the server and the page in a real browser.

Oracles: a scene's own slopes (:mod:`gpulf.simulate`) for click-to-focus; the library calls
(:func:`gpulf.render_slice` with ``fir.design(...).keep(...)`` taps, or with the passband and
``method="fft"``, itself checked against :func:`gpulf.filter` with ``method="frequency"``),
quantised to 8 bits like the page's images
(:func:`gpulf.figures.to_uint8`), for every image served; the real ``gpulf`` parser for the
command lines the page hands out; :func:`gpulf.geometry.slope_range` for the depth inputs.

The browser tests drive Debian's chromium through chromedriver (selenium). They skip with
the reason where either is missing, and fail instead when ``GPULF_REQUIRE_TOOLS`` names
``browser`` (CI sets it). ``GPULF_VIEW_SCREENSHOT=PATH`` also saves the README's screenshot.
"""

from __future__ import annotations

import base64
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings as hsettings, strategies as st

import gpulf
from gpulf import backends, design, fir, geometry, io, simulate
from gpulf.cli import build_parser, main
from gpulf.cli._options import passband_from_args
from gpulf.errors import ParameterError
from gpulf.figures import to_uint8
from gpulf.io.png import decode_png
from gpulf.view import Session, Settings, ViewServer, local_slope
from gpulf.view.server import Latest, Superseded

REPO = Path(__file__).resolve().parent.parent
STATIC = REPO / "gpulf" / "view" / "static"

#: Three textured planes at slopes that are no multiple of the slope grid, a physical
#: geometry (scale 10 px m, zero slope at 2 m), light noise; 7x7 views of 64x64 pixels.
SLOPES = (1.15, 0.35, -0.55)
SCENE = {
    "geometry": {"views": [7, 7], "size": [64, 64], "spacing": 0.01, "focal": 0.01, "pitch": 1e-5,
                 "focus_depth": 2.0},
    "layers": [
        {"type": "plane", "slope": SLOPES[0], "seed": 21, "mean": 0.45, "contrast": 0.2},
        {"type": "plane", "slope": SLOPES[1], "seed": 22, "mean": 0.6, "contrast": 0.2,
         "extent": {"shape": "rect", "center": [18, 42], "size": [30, 36]}},
        {"type": "plane", "slope": SLOPES[2], "seed": 23, "mean": 0.4, "contrast": 0.2,
         "extent": {"shape": "disc", "center": [45, 19], "radius": 17}},
    ],
    "effects": [{"type": "gaussian", "sigma": 0.03}],
}


@pytest.fixture(scope="module")
def scene():
    return simulate.render(SCENE)


@pytest.fixture(scope="module")
def scene_file(scene, tmp_path_factory):
    path = tmp_path_factory.mktemp("view") / "scene.npz"
    io.write(path, scene.lightfield())
    return path


def interior(scene, layer: int, margin: int = 8) -> tuple[int, int]:
    """A pixel of ``view`` where only ``layer`` is visible within ``margin`` pixels in every view."""
    vis = scene.visible
    nv, nu = vis.shape[2:]
    for v in range(margin, nv - margin):
        for u in range(margin, nu - margin):
            if np.all(vis[:, :, v - margin:v + margin + 1, u - margin:u + margin + 1] == layer):
                return v, u
    raise AssertionError(f"layer {layer} has no interior pixel")


# --- click-to-focus: the local slope estimate -----------------------------------------------


@pytest.mark.parametrize("layer", range(3))
def test_local_slope_finds_each_layer(scene, layer):
    v, u = interior(scene, layer)
    est = local_slope(scene.lightfield(), (3, 3), (v, u))
    assert abs(est.slope - SLOPES[layer]) < 0.05
    assert est.contrast > 0.5 and est.point == (v, u) and est.view == (3, 3)


@hsettings(max_examples=8, deadline=None)
@given(slope=st.floats(-2.5, 2.5), t=st.integers(0, 4), s=st.integers(0, 4), seed=st.integers(0, 50))
def test_local_slope_of_a_plane_from_any_view(slope, t, s, seed):
    lf = simulate.plane_lf((5, 5, 40, 40), slope, seed=seed)
    est = local_slope(lf, (t, s), (20, 20), limit=3.0)
    assert abs(est.slope - slope) < 0.05


def test_local_slope_ignores_invalid_samples_and_reads_a_memmap(tmp_path):
    lf = simulate.plane_lf((5, 5, 40, 40, 1), 0.8, seed=3)
    lf[1, 2, 15:25, 15:25] = np.nan  # non-finite samples weigh nothing
    with io.atomic_npy(tmp_path / "p.npy", lf.shape, np.float32) as mm:
        mm[...] = lf
    mapped = io.read(tmp_path / "p.npy")
    assert isinstance(mapped.data, np.memmap)
    assert abs(local_slope(mapped, (2, 2), (20, 20)).slope - 0.8) < 0.05
    w = np.ones(lf.shape[:4], np.float32)
    w[0] = 0.0  # a weight of 0 removes a whole row of views; the rest still agree
    w[1, 2, 15:25, 15:25] = 0.0  # and where the samples were NaN
    assert abs(local_slope(gpulf.LightField(np.nan_to_num(lf), w), (2, 2), (20, 20)).slope - 0.8) < 0.05


@pytest.mark.parametrize("kwargs, words", [
    (dict(view=(0, 0), point=(40, 3)), "point[0]"),
    (dict(view=(5, 0), point=(3, 3)), "view[0]"),
    (dict(view=(0, 0), point=(3, 3), radius=0), "radius"),
    (dict(view=(0, 0), point=(3, 3), limit=-1), "limit"),
])
def test_local_slope_refuses_bad_arguments(kwargs, words):
    lf = simulate.plane_lf((5, 5, 40, 40), 0.3)
    with pytest.raises(ParameterError, match=words.replace("[", r"\[").replace("]", r"\]")):
        local_slope(lf, **kwargs)


def test_local_slope_needs_two_views_and_valid_samples():
    with pytest.raises(ParameterError, match="at least 2 views"):
        local_slope(np.zeros((1, 1, 8, 8)), (0, 0), (4, 4))
    with pytest.raises(ParameterError, match="no valid samples"):
        local_slope(np.full((3, 3, 8, 8), np.nan), (1, 1), (4, 4))


# --- settings and their command lines -----------------------------------------------------


def test_settings_defaults_and_errors_name_the_parameter():
    s = Settings.parse({}, (7, 5))
    assert s.view == (3, 2) and s.family == "hyperfan" and s.method == "spatial"
    swapped = Settings.parse({"slope1": "2", "slope2": "-1"}, (3, 3))
    assert (swapped.slope1, swapped.slope2) == (-1.0, 2.0)
    for q, words in [({"bw": "0.9"}, "bw must be in"), ({"keep": "0"}, "keep"), ({"t": "3"}, "t must be"),
                     ({"family": "cone"}, "family must be one of"), ({"slope1": "x"}, "slope1 must be a number"),
                     ({"backend": "cuda"}, "backend must be one of"), ({"device": "-1"}, "device")]:
        with pytest.raises(gpulf.GpulfError, match=words):
            Settings.parse(q, (3, 3))


@pytest.mark.parametrize("q", [
    {"family": "hyperfan", "slope1": "-0.3", "slope2": "1.237", "bw": "0.04", "hypercone_bw": "0.07",
     "hypercone_method": "direct", "keep": "0.013", "backend": "numpy", "device": "0", "t": "1", "s": "2"},
    {"family": "dualfan", "slope1": "0.1", "slope2": "0.2", "bw": "0.05", "rolloff": "butter", "order": "4"},
    {"family": "plane", "slope1": "0.4", "slope2": "0.6"},
    {"family": "hypercone", "bw": "0.02", "method": "exact"},
    {"family": "gaussian", "bw": "0.12"},
])
def test_command_lines_parse_to_the_same_passband(q):
    """The real CLI parser reads back the passband, view and kept taps the page used."""
    s = Settings.parse(q, (3, 3))
    lines = s.commands("in put.npz", "out.png")
    assert lines["current"] == lines[s.method]
    for name, command, method in (("spatial", "render", "spatial"), ("exact", "render", "fft"),
                                  ("filter", "filter", "frequency")):
        argv = shlex.split(lines[name])
        assert argv[:4] == ["gpulf", command, "in put.npz", "out.png"]
        args = build_parser().parse_args(argv[1:])
        assert passband_from_args(args) == s.passband()
        assert tuple(args.view) == s.view and args.method == method
    spatial = build_parser().parse_args(shlex.split(lines["spatial"])[1:])
    assert spatial.keep == s.keep and spatial.backend == s.backend
    if s.family == "plane":
        assert s.passband().params["slope"] == pytest.approx(0.5)


# --- the scheduler: newest first, no queue --------------------------------------------------


def test_latest_runs_the_newest_waiting_job_and_supersedes_the_others():
    latest, started, release = Latest(), threading.Event(), threading.Event()
    results: dict[str, object] = {}

    def first():
        started.set()
        release.wait(10)
        return "first"

    def submit(name, job):
        try:
            results[name] = latest.run(job)
        except Superseded:
            results[name] = "superseded"

    threads = [threading.Thread(target=submit, args=("a", first))]
    threads[0].start()
    assert started.wait(10)
    for name in ("b", "c", "d"):  # arrive while "a" runs: only the last may run next
        th = threading.Thread(target=submit, args=(name, lambda n=name: n))
        th.start()
        threads.append(th)
        deadline = time.monotonic() + 10
        while latest._arrivals < len(threads) and time.monotonic() < deadline:
            time.sleep(0.005)
    deadline = time.monotonic() + 10
    while len(results) < 2 and time.monotonic() < deadline:  # b and c give up without running
        time.sleep(0.005)
    assert results == {"b": "superseded", "c": "superseded"}
    release.set()
    for th in threads:
        th.join(10)
    assert results == {"a": "first", "b": "superseded", "c": "superseded", "d": "d"}
    assert latest.ran == 2 and latest.superseded == 2


def test_latest_orders_by_the_clients_numbers():
    latest = Latest()
    assert latest.run(lambda: "five", "page", 5) == "five"
    with pytest.raises(Superseded):  # sent before 5, arrived after it
        latest.run(lambda: "four", "page", 4)
    assert latest.run(lambda: "other", "another page", 1) == "other"  # pages never supersede each other
    assert latest.run(lambda: "six", "page", 6) == "six"


# --- the server over HTTP -------------------------------------------------------------------


@pytest.fixture(scope="module")
def server(scene_file):
    srv = ViewServer(Session(scene_file)).start()
    yield srv
    srv.close()


def get(srv, path, headers=None):
    req = urllib.request.Request(srv.url.rstrip("/") + path, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=120) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


def spatial_oracle(lf, pb, keep, view, backend=None, device=None):
    taps = fir.design(pb, views=lf.views).keep(fraction=keep)
    img = gpulf.render_slice(lf, taps, view, backend=backend, device=device)
    return to_uint8(img[..., 0] if img.shape[-1] == 1 else img)


def exact_oracle(lf, pb, view):
    """The exact view, ``gpulf.render_slice(method="fft")``, after checking it against the
    whole light field filtered by ``gpulf.filter(method="frequency", boundary="zero")``."""
    out = gpulf.render_slice(lf, pb, view, method="fft")
    full = gpulf.filter(lf.data, pb, method="frequency", weight=lf.weight, boundary="zero")[view]
    assert np.abs(out - full).max() < 1e-5  # float32 round-off of the transforms
    return to_uint8(out[..., 0] if out.shape[-1] == 1 else out)


def test_server_renders_what_the_library_renders(server, scene):
    lf = scene.lightfield()
    pb = design.passband("hyperfan", slope1=0.2, slope2=0.5, bw=0.04)
    q = "slope1=0.2&slope2=0.5&bw=0.04&keep=0.01&backend=numpy&t=2&s=5"
    status, headers, body = get(server, "/api/render.png?" + q)
    assert status == 200 and headers["Content-Type"] == "image/png"
    np.testing.assert_array_equal(decode_png(body), spatial_oracle(lf, pb, 0.01, (2, 5), backend="numpy"))
    meta = json.loads(headers["X-Gpulf-Info"])
    assert meta["method"] == "spatial" and meta["backend"] == "numpy" and meta["view"] == [2, 5]
    assert meta["taps"] == len(fir.design(pb, views=lf.views).keep(fraction=0.01)) and meta["render_s"] > 0
    status, headers, body = get(server, "/api/render.png?" + q.replace("keep=0.01", "method=exact"))
    assert status == 200 and json.loads(headers["X-Gpulf-Info"])["method"] == "exact"
    np.testing.assert_array_equal(decode_png(body), exact_oracle(lf, pb, (2, 5)))
    status, _, body = get(server, "/api/input.png?t=6&s=0")
    np.testing.assert_array_equal(decode_png(body), to_uint8(lf.data[6, 0, ..., 0]))


def test_first_render_keeps_few_enough_taps_for_a_second_of_cpu_work():
    small = Session(gpulf.LightField(simulate.plane_lf((5, 5, 32, 32, 1), 0.5)))
    assert small.info()["keep"] == 0.02  # 321,489 taps x 1,024 pixels: 2 % is cheap
    big = Session(gpulf.LightField(np.zeros((5, 5, 256, 256, 3), np.float32)))
    info = big.info()
    total = len(fir.design(design.passband("hyperfan", slope1=info["slope_range"][0],
                                           slope2=info["slope_range"][1], bw=0.035), views=(5, 5)))
    assert info["keep"] == pytest.approx(1e9 / (total * 256 * 256 * 3), rel=0.05) and info["keep"] < 0.02


def test_server_focus_info_and_commands(server, scene):
    v, u = interior(scene, 2)
    status, _, body = get(server, f"/api/focus?t=3&s=3&v={v}&u={u}")
    assert status == 200 and abs(json.loads(body)["slope"] - SLOPES[2]) < 0.05
    info = json.loads(get(server, "/api/info")[2])
    assert info["shape"] == [7, 7, 64, 64, 1] and info["centre"] == [3, 3]
    assert info["geometry"]["scale"] == pytest.approx(10.0) and info["geometry"]["inv0"] == pytest.approx(0.5)
    assert {(d["backend"], d["label"]) for d in info["devices"]} == set(backends.available())
    lo, hi = info["slope_range"]
    assert lo <= min(SLOPES) + 0.2 and hi >= max(SLOPES) - 0.2  # the estimate spans the scene
    status, headers, body = get(server, "/api/settings.sh?slope1=0.1&slope2=0.3&method=exact")
    assert status == 200 and "attachment" in headers["Content-Disposition"]
    text = body.decode()
    assert "--method fft" in text.splitlines()[2] and "gpulf filter" in text and "--method frequency" in text


@pytest.mark.parametrize("path, status, words", [
    ("/api/render.png?bw=0.9", 400, "bw must be in"),
    ("/api/render.png?t=99", 400, "t must be in"),
    ("/api/render.png?bandwidth=0.1", 400, "bandwidth"),
    ("/api/render.png?seq=x", 400, "seq must be"),
    ("/api/focus?t=0&s=0&v=500&u=1", 400, "v must be in"),
    ("/api/focus?t=0&s=0&v=5&u=1&limit=0", 400, "limit must be in"),
    ("/api/focus?t=0&s=0&v=5", 400, "u is missing"),
    ("/api/input.png?t=x&s=0", 400, "t must be an integer"),
    ("/static/../gpulf/__init__.py", 404, "not found"),
    ("/static/%2e%2e/session.py", 404, "not found"),
    ("/../../../../etc/passwd", 404, "not found"),
    ("/static/", 404, "not found"),
])
def test_server_answers_misuse_with_a_message_and_keeps_running(server, path, status, words):
    got, _, body = get(server, path)
    assert got == status and words in json.loads(body)["error"]
    assert get(server, "/api/info")[0] == 200  # still serving


def test_server_serves_only_loopback_names_and_get(server):
    assert get(server, "/", {"Host": "example.com"})[0] == 403  # DNS rebinding
    assert get(server, "/", {"Host": f"localhost:{server.port}"})[0] == 200
    req = urllib.request.Request(server.url + "api/info", data=b"x", method="POST")
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req, timeout=30)
    assert e.value.code == 405
    with pytest.raises(ParameterError, match="cannot listen"):
        ViewServer(server._httpd.session, server.port)  # the port is taken


def test_server_survives_an_unexpected_failure(scene_file, monkeypatch):
    session = Session(scene_file)
    monkeypatch.setattr(session, "render", lambda settings: 1 / 0)
    with ViewServer(session).start() as srv:
        status, _, body = get(srv, "/api/render.png")
        assert status == 500 and "ZeroDivisionError" in json.loads(body)["error"]
        assert get(srv, "/api/info")[0] == 200


def test_page_assets_are_local_and_shipped():
    names = {p.name for p in STATIC.iterdir()}
    assert names == {"index.html", "app.js", "app.css"}
    for p in STATIC.iterdir():
        text = p.read_text()
        assert "http://" not in text and "https://" not in text, f"{p.name} refers to another site"
    html = (STATIC / "index.html").read_text()
    assert 'src="/static/app.js"' in html and 'href="/static/app.css"' in html


@pytest.mark.slow
def test_wheel_ships_the_page(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(tmp_path), str(REPO)], check=True, capture_output=True, timeout=300)
    (wheel,) = tmp_path.glob("gpulf-*.whl")
    with zipfile.ZipFile(wheel) as z:
        for name in ("index.html", "app.js", "app.css"):
            assert z.read(f"gpulf/view/static/{name}") == (STATIC / name).read_bytes()


# --- the command ----------------------------------------------------------------------------


def test_cli_errors(tmp_path, capsys):
    assert main(["view", str(tmp_path / "missing.npz"), "--no-browser"]) == 1
    assert "no such file" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "x.npz"), "--port", "70000"]) == 2
    assert "--port" in capsys.readouterr().err


def test_cli_serves_until_ctrl_c(scene_file):
    p = subprocess.Popen([sys.executable, "-m", "gpulf", "view", str(scene_file), "--no-browser", "--port", "0"],
                         stderr=subprocess.PIPE, text=True)
    try:
        line = ""
        deadline = time.monotonic() + 120
        while "http://" not in line and time.monotonic() < deadline:
            line = p.stderr.readline()
        url = line[line.index("http://"):].split()[0]
        with urllib.request.urlopen(url + "api/info", timeout=60) as r:
            assert json.loads(r.read())["shape"] == [7, 7, 64, 64, 1]
        p.send_signal(signal.SIGINT)
        assert p.wait(60) == 0
        assert "stopped" in p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


@pytest.mark.parametrize("method", ["spatial", "exact"])
def test_render_command_line_reproduces_the_served_view(server, tmp_path, method):
    q = f"slope1=0.1&slope2=0.6&bw=0.05&keep=0.02&backend=numpy&device=0&t=4&s=1&method={method}"
    status, _, body = get(server, "/api/render.png?" + q)
    assert status == 200
    line = json.loads(get(server, "/api/commands?" + q)[2])["current"]
    out = tmp_path / "cli.png"
    argv = shlex.split(line)
    argv[3] = str(out)
    assert main(["--quiet", *argv[1:]]) == 0
    served = decode_png(body)[..., 0]
    written = decode_png(out.read_bytes())
    written = written if written.ndim == 2 else written[..., 0]
    # the CLI quantises in float32, the page in float64: a rounding tie may land one level apart
    assert np.abs(served.astype(int) - written.astype(int)).max() <= 1
    assert np.mean(served != written) < 0.01


# --- the page in a real browser ---------------------------------------------------------------

REQUIRE_BROWSER = "browser" in [t.strip() for t in os.environ.get("GPULF_REQUIRE_TOOLS", "").split(",")]


def _browser_missing() -> str | None:
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install selenium)"
    if not (shutil.which("chromium") or shutil.which("chromium-browser")):
        return "chromium is not installed (apt-get install chromium)"
    if not shutil.which("chromedriver"):
        return "chromedriver is not installed (apt-get install chromium-driver)"
    return None


@pytest.fixture(scope="module")
def driver():
    missing = _browser_missing()
    if missing:
        if REQUIRE_BROWSER:
            pytest.fail(f"GPULF_REQUIRE_TOOLS=browser but {missing}")
        pytest.skip(missing)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium") or shutil.which("chromium-browser")
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1360,900",
              "--disable-extensions", "--no-first-run"):
        opts.add_argument(a)
    # the system chromedriver: selenium must not look for (download) one of its own
    d = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=opts)
    d.set_script_timeout(60)
    yield d
    d.quit()


def wait_for(d, script, timeout=90.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = d.execute_script(script)
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for: {script}; page error: {d.execute_script(ERROR)!r}")


ERROR = "const e = document.getElementById('error'); return e.hidden ? '' : e.textContent;"
RENDERED = ("const f = document.getElementById('filtered');"
            "return f.dataset.query === query() && !document.body.classList.contains('busy') && f.dataset.query;")


def shown(d, img="filtered") -> np.ndarray:
    """The PNG the page shows in ``img``, decoded."""
    b64 = d.execute_async_script(
        "const done = arguments[arguments.length - 1];"
        f"fetch(document.getElementById('{img}').src).then(r => r.arrayBuffer()).then(b => {{"
        "  const a = new Uint8Array(b); let s = '';"
        "  for (let i = 0; i < a.length; i += 8192) s += String.fromCharCode.apply(null, a.subarray(i, i + 8192));"
        "  done(btoa(s)); });")
    return decode_png(base64.b64decode(b64))


def set_value(d, element_id, value):
    """Type a value into an input and commit it (Enter fires its change event)."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    el = d.find_element(By.ID, element_id)
    el.clear()
    el.send_keys(str(value), Keys.ENTER)


def page_settings(d) -> dict:
    return dict(x.split("=", 1) for x in wait_for(d, RENDERED).split("&"))


def click_pixel(d, img_id, v, u, shift=False):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    img = d.find_element(By.ID, img_id)
    nv, nu = d.execute_script("const i = arguments[0]; return [i.naturalHeight, i.naturalWidth];", img)
    w, h = img.size["width"], img.size["height"]
    dx, dy = (u + 0.5) * w / nu - w / 2, (v + 0.5) * h / nv - h / 2  # offsets from the centre
    chain = ActionChains(d)
    if shift:
        chain.key_down(Keys.SHIFT)
    chain.move_to_element_with_offset(img, dx, dy).click()
    if shift:
        chain.key_up(Keys.SHIFT)
    chain.perform()


@pytest.fixture()
def page(driver, server):
    driver.get(server.url)
    wait_for(driver, RENDERED)
    return driver


def test_page_shows_what_the_library_renders_as_controls_change(page, scene):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.select import Select

    d, lf = page, scene.lightfield()
    q = page_settings(d)
    default = backends.get()
    assert q["backend"] == default.name and q["method"] == "spatial"

    set_value(d, "slope1", 0.25)
    set_value(d, "slope2", 0.45)
    set_value(d, "bw", 0.05)
    set_value(d, "keep", 0.01)
    q = page_settings(d)
    assert (q["slope1"], q["slope2"], q["bw"], q["keep"]) == ("0.25", "0.45", "0.05", "0.01")
    pb = design.passband("hyperfan", slope1=0.25, slope2=0.45, bw=0.05)
    np.testing.assert_array_equal(shown(d), spatial_oracle(lf, pb, 0.01, (3, 3), backend=default))
    info = json.loads(d.find_element(By.ID, "filtered").get_attribute("data-info"))
    assert info["method"] == "spatial" and info["backend"] == default.name
    text = d.find_element(By.ID, "render-info").text
    assert "render" in text and default.name in text and "of" in text and "taps" in text

    Select(d.find_element(By.ID, "backend")).select_by_value("numpy:0")
    set_value(d, "t", 1)
    q = page_settings(d)
    assert (q["backend"], q["t"]) == ("numpy", "1")
    np.testing.assert_array_equal(shown(d), spatial_oracle(lf, pb, 0.01, (1, 3), backend="numpy"))
    wait_for(d, "return document.getElementById('input').dataset.view === '1,3'")
    np.testing.assert_array_equal(shown(d, "input"), to_uint8(lf.data[1, 3, ..., 0]))

    d.find_element(By.CSS_SELECTOR, "input[name=method][value=exact]").click()
    Select(d.find_element(By.ID, "family")).select_by_value("dualfan")
    q = page_settings(d)
    assert (q["method"], q["family"]) == ("exact", "dualfan")
    dual = design.passband("dualfan", slope1=0.25, slope2=0.45, bw=0.05)
    np.testing.assert_array_equal(shown(d), exact_oracle(lf, dual, (1, 3)))
    assert "exact" in d.find_element(By.ID, "render-info").text
    command = d.find_element(By.ID, "command").text
    assert command.startswith("gpulf render") and "--method fft" in command and "--dualfan 0.25 0.45" in command


def test_page_two_handled_slider_drags_each_end(page, scene):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    d = page
    set_value(d, "slope1", -0.5)
    set_value(d, "slope2", 1.5)
    for handle, dx in (("slope2-range", -60), ("slope1-range", 40)):
        r = d.find_element(By.ID, handle)
        lim = float(d.find_element(By.ID, "slope-limit").get_attribute("value"))
        w = r.size["width"]
        x = 7 + (float(r.get_attribute("value")) + lim) / (2 * lim) * (w - 14) - w / 2  # the thumb (14 px)
        ActionChains(d).move_to_element_with_offset(r, x, 0).click_and_hold().move_by_offset(dx // 2, 0) \
            .move_by_offset(dx - dx // 2, 0).release().perform()
    q = page_settings(d)
    lo, hi = float(q["slope1"]), float(q["slope2"])
    assert -0.5 < lo < hi < 1.5  # both ends moved inwards, in order
    pb = design.passband("hyperfan", slope1=lo, slope2=hi, bw=float(q["bw"]))
    np.testing.assert_array_equal(shown(d), spatial_oracle(scene.lightfield(), pb, float(q["keep"]), (3, 3),
                                                           backend=q["backend"], device=int(q["device"])))


def test_page_depth_inputs_follow_the_geometry(page, scene):
    set_value(page, "near", 1.8)
    set_value(page, "far", 2.6)
    q = page_settings(page)
    lo, hi = geometry.slope_range(1.8, 2.6, scene.scene.grid.geometry)
    assert float(q["slope1"]) == pytest.approx(lo, abs=1e-4)
    assert float(q["slope2"]) == pytest.approx(hi, abs=1e-4)
    note = page.execute_script("return document.getElementById('depth-note').textContent")
    assert "1.800 m" in note and "2.600 m" in note


def test_page_click_to_focus_lands_on_the_clicked_layer(page, scene):
    d = page
    v, u = interior(scene, 1)
    click_pixel(d, "filtered", v, u)
    wait_for(d, f"return document.getElementById('focus-info').dataset.point === '{v},{u}'")
    q = page_settings(d)
    lo, hi = float(q["slope1"]), float(q["slope2"])
    assert abs((lo + hi) / 2 - SLOPES[1]) < 0.1 and lo <= SLOPES[1] <= hi
    assert hi - lo == pytest.approx(0.2, abs=1e-3)  # the default click width, +-0.1

    v2, u2 = interior(scene, 2)
    click_pixel(d, "input", v2, u2, shift=True)  # widen to the second layer
    wait_for(d, f"return document.getElementById('focus-info').dataset.point === '{v2},{u2}'")
    q = page_settings(d)
    lo, hi = float(q["slope1"]), float(q["slope2"])
    assert abs(lo - (SLOPES[2] - 0.1)) < 0.1 and abs(hi - (SLOPES[1] + 0.1)) < 0.1
    assert d.execute_script("return document.querySelectorAll('#filtered + .marks .mark').length") == 2


def test_page_shows_errors_and_recovers(page):
    set_value(page, "bw", 0.9)
    message = wait_for(page, ERROR)
    assert "bw must be in (0, 0.5]" in message
    set_value(page, "bw", 0.04)
    wait_for(page, RENDERED)
    assert page.execute_script(ERROR) == ""


def test_page_supersedes_a_burst_instead_of_queueing_it(page, server):
    """Five settings in a row while the exact method works: the page aborts, the server
    drops the waiting ones, and the image ends on the last setting."""
    page.execute_script("document.querySelector('input[name=method][value=exact]').checked = true;")
    before = server.latest.ran
    page.execute_script(
        "for (const bw of [0.021, 0.022, 0.023, 0.024, 0.025]) {"
        "  document.getElementById('bw').value = bw;"
        "  document.getElementById('bw').dispatchEvent(new Event('change')); }")
    q = page_settings(page)
    assert q["bw"] == "0.025" and q["method"] == "exact"
    assert server.latest.ran - before <= 3  # the first, perhaps one more, and the last: no queue of five


def test_page_screenshot(driver, tmp_path):
    """The README's picture: the built-in demo scene (noisy planes behind near particles),
    with a physical geometry (depths in metres), focused by a click on the middle plane."""
    demo = simulate.render(simulate.demo_scene(geometry=dict(SCENE["geometry"], views=[9, 9], size=[128, 128])))
    lf = demo.lightfield()
    path = tmp_path / "demo.npz"
    io.write(path, lf)
    with ViewServer(Session(path)).start() as srv:
        driver.get(srv.url)
        wait_for(driver, RENDERED)
        click_pixel(driver, "input", 30, 90)
        wait_for(driver, "return document.getElementById('focus-info').dataset.point === '30,90'")
        q = page_settings(driver)
        assert abs((float(q["slope1"]) + float(q["slope2"])) / 2 - 0.7) < 0.1  # the middle plane
        set_value(driver, "slope1", 0.0)  # then widen by hand to all three planes
        set_value(driver, "slope2", 1.4)
        wait_for(driver, RENDERED)
        shot = tmp_path / "view.png"
        driver.save_screenshot(str(shot))
    img = decode_png(shot.read_bytes())
    assert img.shape[0] > 400 and img.shape[1] > 800
    target = os.environ.get("GPULF_VIEW_SCREENSHOT")
    if target:
        shutil.copyfile(shot, target)
