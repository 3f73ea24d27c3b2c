"""Every notebook in JupyterLab as a person runs it: Restart Kernel and Run All, then look.

For each notebook: no error on screen, every code cell run, and as many pictures as the notebook
saves figures (each ``run.savefig`` figure is also shown). For the explorer: moving the L slider
and the scheme toggle changes the picture's pixels in place. The latencies are a benchmark figure,
printed and written to ``build/browser/latency.json`` with their goal (0.5 s median); the test only
bounds each one by what a broken explorer would exceed by far (``BROKEN_S``), never by the goal: a
timed assertion on a shared 2-core machine rejects good work at random.
"""
from __future__ import annotations

import io
import json
import re
import statistics
import time
import urllib.request

import nbformat
import pytest

from stewart import paths
from stewart.reproduction import pipeline

NOTEBOOKS = sorted(p.name for p in paths.NOTEBOOKS.glob("*.ipynb"))
LATENCY_FILE = paths.BUILD / "browser" / "latency.json"
#: The explorer's goal, a benchmark figure (reported, never asserted).
GOAL_MEDIAN_S = 0.5
#: A picture that takes this long after a release is a broken explorer, not a slow machine.
BROKEN_S = 10.0


def _expected_figures(name):
    nb = nbformat.read(paths.NOTEBOOKS / name, as_version=4)
    return sum(c.source.count("run.savefig(") for c in nb.cells if c.cell_type == "code")


def _wait(driver, cond, timeout, what):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(0.25)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _kernel_idle(lab, name):
    with urllib.request.urlopen(f"{lab['base']}/api/sessions?token={lab['token']}", timeout=5) as r:
        sessions = json.load(r)
    states = [s["kernel"]["execution_state"] for s in sessions if s["path"].endswith(name)]
    return states and all(s == "idle" for s in states)


def open_notebook(driver, lab, name):
    from selenium.webdriver.common.by import By

    driver.get(f"{lab['base']}/lab/tree/{name}?reset&token={lab['token']}")  # reset: only this tab open
    _wait(driver, lambda: driver.find_elements(By.CSS_SELECTOR, ".jp-NotebookPanel .jp-Cell"), 60, "the notebook")
    _wait(driver, lambda: _kernel_idle(lab, name), 60, "the kernel")


def restart_and_run_all(driver, lab, name, timeout=600):
    from selenium.webdriver.common.by import By

    menu = _wait(driver, lambda: [m for m in driver.find_elements(By.CSS_SELECTOR, ".lm-MenuBar-item")
                                  if m.text.strip() == "Kernel"], 30, "the Kernel menu")
    menu[0].click()
    item = _wait(driver, lambda: driver.find_elements(
        By.CSS_SELECTOR, '.lm-Menu-item[data-command="runmenu:restart-and-run-all"]'), 10, "Restart Kernel and Run All")
    item[0].click()
    accept = _wait(driver, lambda: driver.find_elements(By.CSS_SELECTOR, ".jp-Dialog .jp-mod-accept"), 10, "the dialog")
    accept[0].click()
    t0 = time.monotonic()

    def done():
        prompts = [p.text.strip() for p in driver.find_elements(
            By.CSS_SELECTOR, ".jp-NotebookPanel:not(.lm-mod-hidden) .jp-CodeCell .jp-InputArea-prompt")]
        return (prompts and all(re.fullmatch(r"\[\d+\]:", p) for p in prompts) and _kernel_idle(lab, name)
                and prompts)
    prompts = _wait(driver, done, timeout, f"{name} to run (prompts still [*] or [ ])")
    return prompts, time.monotonic() - t0


def shut_down(lab, name):
    """Stop the notebook's kernel (the next notebook gets the machine's cores)."""
    with urllib.request.urlopen(f"{lab['base']}/api/sessions?token={lab['token']}", timeout=5) as r:
        sessions = json.load(r)
    for s in sessions:
        if s["path"].endswith(name):
            req = urllib.request.Request(f"{lab['base']}/api/sessions/{s['id']}?token={lab['token']}", method="DELETE")
            urllib.request.urlopen(req, timeout=30).close()


VISIBLE = """
const panel = document.querySelector('.jp-NotebookPanel:not(.lm-mod-hidden)');
const out = {images: [], errors: []};
for (const cell of panel.querySelectorAll('.jp-Cell')) {
  const key = cell.getAttribute('data-windowed-list-index');
  cell.querySelectorAll('.jp-OutputArea-output img').forEach((img, k) =>
    out.images.push([key + ':' + k, img.complete ? img.naturalWidth : 0]));
  cell.querySelectorAll('.jp-OutputArea-output[data-mime-type="application/vnd.jupyter.stderr"]').forEach(e => {
    if (/Traceback|Error|Exception/.test(e.textContent)) out.errors.push(e.textContent.slice(0, 500)); });
}
return out;
"""


def scroll_through(driver, shot):
    """Scroll the notebook top to bottom as a person would (Lab renders only the cells in view).

    Returns the error outputs seen and ``{cell:image: natural width}`` of every picture, and saves
    a screenshot of each picture in the middle of the screen (``<shot>-N.png``).
    """
    outer = driver.execute_script("""
      const panel = document.querySelector('.jp-NotebookPanel:not(.lm-mod-hidden)');
      let best = null;
      for (const el of panel.querySelectorAll('*')) {
        const oy = getComputedStyle(el).overflowY;
        if ((oy === 'auto' || oy === 'scroll') && el.scrollHeight - el.clientHeight > 10 &&
            (!best || el.scrollHeight > best.scrollHeight)) best = el;
      }
      return best;""")  # the notebook's scroll container, whichever element Lab makes it
    assert outer is not None, "no scrollable notebook area"
    driver.execute_script("arguments[0].scrollTop = 0", outer)
    images, errors = {}, []
    while True:
        # let the cells now in view render and their pictures decode: poll, rather than a fixed pause
        for _ in range(40):
            time.sleep(0.1)
            seen = driver.execute_script(VISIBLE)
            if all(w > 0 for _, w in seen["images"]):
                break
        for k, w in seen["images"]:
            images[k] = max(w, images.get(k, 0))
        errors += [e for e in seen["errors"] if e not in errors]
        moved = driver.execute_script("const o = arguments[0], t = o.scrollTop; o.scrollTop += 0.7 * o.clientHeight;"
                                      " return o.scrollTop > t", outer)
        if not moved:
            break
    # then each picture in the middle of the screen, as a person looks at it (and a screenshot of it)
    for n, key in enumerate(sorted(images, key=lambda k: tuple(map(int, k.split(":")))), 1):
        cell, k = key.split(":")
        width = driver.execute_script(
            "const img = document.querySelector('.jp-NotebookPanel:not(.lm-mod-hidden) "
            "[data-windowed-list-index=\"' + arguments[0] + '\"]').querySelectorAll('.jp-OutputArea-output img')[arguments[1]];"
            "img.scrollIntoView({block: 'center'}); return img.complete ? img.naturalWidth : 0", cell, int(k))
        images[key] = min(images[key], width)
        driver.save_screenshot(f"{shot}-{n}.png")
    return errors, images


def _parameters_not_honoured(name, out) -> list:
    """What :func:`stewart.reproduction.pipeline.param_run` checks of a run with the test set, for Lab's run into ``out``."""
    wanted = pipeline.test_parameters(paths.NOTEBOOKS / name, json.loads(pipeline.TEST_PARAMETERS_FILE.read_text()))
    return pipeline.parameters_not_honoured(name.removesuffix(".ipynb"), out, wanted)


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_restart_and_run_all_shows_every_figure_and_no_error(name, lab_server, driver, screenshots):
    """Also the non-default run of each notebook Lab runs with its test set (make test's suite leaves it here).

    Its results record exactly the test set, and ``figures/``, ``results/`` stay as they were.
    """
    open_notebook(driver, lab_server, name)
    prompts, seconds = restart_and_run_all(driver, lab_server, name)
    errors, images = scroll_through(driver, screenshots / f"lab-{name.removesuffix('.ipynb')}")
    loaded = [k for k, width in images.items() if width > 0]
    print(f"{name}: {len(prompts)} cells run in {seconds:.1f} s, {len(loaded)} pictures")
    shut_down(lab_server, name)
    assert not errors, errors
    assert len(loaded) == len(images) == _expected_figures(name), images
    if name not in pipeline.LAB_AT_DEFAULTS:
        assert not _parameters_not_honoured(name, lab_server["out"]), _parameters_not_honoured(name, lab_server["out"])
    assert pipeline.reproduction_snapshot() == lab_server["before"], "a Lab run changed figures/ or results/"


INSTRUMENT = """
const root = document.querySelector('.jp-NotebookPanel:not(.lm-mod-hidden) .stewart-explorer');
const img = root.querySelector('img');
const status = root.querySelector('.widget-html');
window.__ex = {released: null, changed: null, statuses: []};
document.addEventListener('pointerup', () => { window.__ex.released = performance.now(); window.__ex.changed = null; }, true);
new MutationObserver(() => {
  img.decode().then(() => { window.__ex.changed = performance.now(); }, () => {});
}).observe(img, {attributes: true, attributeFilter: ['src']});
new MutationObserver(() => window.__ex.statuses.push(status.textContent))
  .observe(status, {subtree: true, childList: true, characterData: true});
"""


def _picture(el):
    from PIL import Image

    el.parent.execute_script("arguments[0].scrollIntoView({block: 'center'})", el)

    return Image.open(io.BytesIO(el.screenshot_as_png)).convert("RGB")


def _changed_fraction(a, b):
    from PIL import ImageChops

    if a.size != b.size:
        raise AssertionError(f"the picture changed size: {a.size} -> {b.size}")
    diff = ImageChops.difference(a, b).convert("L").point(lambda v: 255 if v > 16 else 0)
    return sum(diff.histogram()[255:]) / (a.size[0] * a.size[1])


def _settle(driver, timeout=30):
    """Wait for the explorer to finish: the picture decoded after the last release, controls enabled."""
    from selenium.webdriver.common.by import By

    def ready():
        ex = driver.execute_script("return window.__ex")
        busy = driver.find_elements(By.CSS_SELECTOR, ".stewart-explorer .stewart-busy")
        return ex["released"] is not None and ex["changed"] is not None and ex["changed"] > ex["released"] and not busy
    _wait(driver, ready, timeout, "the explorer's new picture")
    ex = driver.execute_script("return window.__ex")
    return (ex["changed"] - ex["released"]) / 1000.0


def test_the_explorer_redraws_in_place(lab_server, driver, screenshots):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    open_notebook(driver, lab_server, "explore.ipynb")
    restart_and_run_all(driver, lab_server, "explore.ipynb")
    root = driver.find_element(By.CSS_SELECTOR, ".jp-NotebookPanel:not(.lm-mod-hidden) .stewart-explorer")
    img = root.find_element(By.CSS_SELECTOR, "img")
    driver.execute_script("arguments[0].scrollIntoView()", root)
    _wait(driver, lambda: driver.execute_script("return arguments[0].naturalWidth", img), 20, "the picture")
    driver.execute_script(INSTRUMENT)
    before = _picture(img)
    handles = root.find_elements(By.CSS_SELECTOR, ".noUi-handle")
    L_handle, wind_handle, ehgo_handle = handles[0], handles[2], handles[4]  # sliders: L, dt | wind, noise | eps
    latencies = []
    for k in range(6):
        ActionChains(driver).click_and_hold(L_handle).move_by_offset(35 if k % 2 == 0 else -20, 0).release().perform()
        latencies.append(_settle(driver))
    after_L = _picture(img)
    implicit = [b for b in root.find_elements(By.CSS_SELECTOR, ".widget-toggle-buttons button") if b.text == "implicit"]
    ActionChains(driver).click(implicit[0]).perform()
    latencies.append(_settle(driver))
    after_scheme = _picture(img)
    img.screenshot(str(screenshots / "explore-moved.png"))
    # the added observer: the high-gain slider off "none" draws a third observer into the same picture
    # (not a latency: a new loop structure compiles once per machine, seconds on a busy one)
    ActionChains(driver).click_and_hold(ehgo_handle).move_by_offset(90, 0).release().perform()
    first_ehgo = _settle(driver, timeout=300)
    after_ehgo = _picture(img)
    ehgo_status = driver.execute_script("return window.__ex.statuses")[-1]
    img.screenshot(str(screenshots / "explore-high-gain.png"))
    statuses = driver.execute_script("return window.__ex.statuses")
    # a wind ten times Section VI's diverges: a short message in place of the picture
    ActionChains(driver).click_and_hold(wind_handle).move_by_offset(600, 0).release().perform()
    err = _wait(driver, lambda: [e for e in root.find_elements(By.CSS_SELECTOR, ".stewart-error") if e.is_displayed()],
                30, "the divergence message")
    driver.save_screenshot(str(screenshots / "explore-diverged.png"))
    median = statistics.median(latencies)
    LATENCY_FILE.parent.mkdir(parents=True, exist_ok=True)
    met = "met" if median <= GOAL_MEDIAN_S else "missed (benchmark figure, not a failure)"
    LATENCY_FILE.write_text(json.dumps({"latencies_s": latencies, "median_s": median,
                                        "goal_median_s": GOAL_MEDIAN_S, "goal": met}, indent=1))
    print(f"explorer: slider/toggle release -> new picture: median {median:.3f} s (goal {GOAL_MEDIAN_S} s: {met}), "
          f"all {[round(x, 3) for x in latencies]}; L moves changed {_changed_fraction(before, after_L):.1%} "
          f"of the pixels, the scheme {_changed_fraction(after_L, after_scheme):.1%}; the high-gain observer added "
          f"in {first_ehgo:.2f} s (its loop compiled, if new to this machine)")
    shut_down(lab_server, "explore.ipynb")
    assert _changed_fraction(before, after_L) > 0.005 and _changed_fraction(after_L, after_scheme) > 0.002
    assert _changed_fraction(after_scheme, after_ehgo) > 0.002
    assert re.search(r"ehgo_eps=0\.\d", ehgo_status), ehgo_status  # the run took a nonzero eps
    assert any("computing" in s for s in statuses), statuses
    assert "simulation diverged" in err[0].text and not img.is_displayed()
    assert len(root.find_elements(By.CSS_SELECTOR, "img")) == 1  # replaced in place, never stacked
    broken = [x for x in latencies if x >= BROKEN_S]  # broken, not slow: see the module docstring
    assert not broken, latencies
