"""GET /: the pose page, served by a real server and driven in headless Chromium (Debian's, via selenium)."""

from __future__ import annotations

import shutil
from pathlib import Path

import httpx
import numpy as np
import pytest

from tests.service.conftest import post_poses, wait_for

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--window-size=1400,1100",
]


def test_page_and_its_files_are_served(server):
    page = httpx.get(server.url + "/", timeout=10)
    assert page.status_code == 200
    assert page.headers["content-type"].startswith("text/html")
    assert "default-src 'self'" in page.headers["content-security-policy"]
    assert 'src="static/page.js"' in page.text
    assert "http" not in page.text.replace("http-equiv", "")  # nothing fetched from elsewhere
    for name, kind in (("page.js", "text/javascript"), ("page.css", "text/css")):
        response = httpx.get(f"{server.url}/static/{name}", timeout=10)
        assert response.status_code == 200
        assert response.headers["content-type"].startswith(kind)
    assert httpx.get(server.url + "/static/index.py", timeout=10).status_code == 404
    assert httpx.get(server.url + "/static/..%2Fpage.py", timeout=10).status_code == 404
    assert "/" not in httpx.get(server.url + "/openapi.json", timeout=10).json()["paths"]


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    if not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()):
        pytest.skip("needs Debian's chromium and chromium-driver: `make system-deps` installs them")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in [*FLAGS, f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}"]:
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    driver.set_page_load_timeout(30)
    yield driver
    driver.quit()


@pytest.fixture(scope="module")
def photo_files(photos, tmp_path_factory):
    folder = tmp_path_factory.mktemp("page-photos")
    names = ["chelsea.jpg", "left.png", "right.webp"]
    for name in names:
        (folder / name).write_bytes(photos[name])
    (folder / "broken.jpg").write_bytes(b"\xff\xd8 this is not a JPEG")
    return folder, names


def _choose(driver, paths) -> None:
    from selenium.webdriver.common.by import By

    field = driver.find_element(By.ID, "files")
    driver.execute_script("arguments[0].value = '';", field)
    field.send_keys("\n".join(str(p) for p in paths))


def test_a_person_drops_photos_and_sees_ranked_poses_and_cameras(server, browser, photo_files, tmp_path):
    from selenium.webdriver.common.by import By

    folder, names = photo_files
    browser.get(server.url + "/")
    assert browser.title == "ADen camera poses"
    status = browser.find_element(By.ID, "status")
    button = browser.find_element(By.ID, "estimate")
    assert not button.is_enabled()

    _choose(browser, [folder / names[0]])
    assert wait_for(lambda: "1 chosen" in status.text)
    assert not button.is_enabled()

    _choose(browser, [folder / n for n in names])
    assert wait_for(lambda: button.is_enabled())
    assert len(browser.find_elements(By.CSS_SELECTOR, "#chosen img")) == 3
    top_k = browser.find_element(By.ID, "topk")
    top_k.clear()
    top_k.send_keys("4")
    button.click()
    assert wait_for(lambda: status.text.startswith("Done"), timeout=60), status.text
    assert "3 photos" in status.text
    assert "tiny" in status.text

    cards = browser.find_elements(By.CSS_SELECTOR, ".image-card")
    assert [c.get_attribute("data-index") for c in cards] == ["0", "1", "2"]
    assert names[1] in cards[1].text
    assert "reference" in cards[0].text
    rows = [len(c.find_elements(By.CSS_SELECTOR, ".hyp-row")) for c in cards]
    assert rows == [1, 4, 4]
    first = cards[0].find_elements(By.CSS_SELECTOR, ".hyp-row")[0].text.split()
    assert first[:4] == ["1", "1.0000", "1.0000", "0.0°"]  # rank, probability, the discriminator's, angle
    probabilities = [float(r.text.split()[1]) for r in cards[1].find_elements(By.CSS_SELECTOR, ".hyp-row")]
    assert probabilities == sorted(probabilities, reverse=True)
    assert "set confidence" in status.text
    assert cards[0].find_elements(By.CSS_SELECTOR, ".mode-row") == []  # the reference's one mode is not listed
    for card in cards[1:]:
        assert "mass within 15° of the best" in card.find_element(By.CSS_SELECTOR, ".modes-summary").text
        masses = [float(r.text.split()[1]) for r in card.find_elements(By.CSS_SELECTOR, ".mode-row")]
        assert 1 <= len(masses) <= 8
        assert masses == sorted(masses, reverse=True)
        assert sum(masses) <= 1.0001
    assert "OpenCV world-to-camera" in browser.find_element(By.ID, "convention").text
    _check_boxes_drawn(server, browser, cards, [folder / n for n in names])

    canvas = browser.find_element(By.ID, "scene")
    assert canvas.get_attribute("data-cameras") == "3"
    inked = browser.execute_script(
        "const c = arguments[0], d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;"
        "let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n;",
        canvas,
    )
    assert inked > 2000  # frustums, grid and dots were drawn
    shot = tmp_path / "pose-page.png"
    assert browser.save_screenshot(str(shot))
    assert shot.stat().st_size > 10_000


def _check_boxes_drawn(server, browser, cards, paths) -> None:
    """Each thumbnail outlines the box the REST answer gives for the same file, where it lies in the photo."""
    from selenium.webdriver.common.by import By

    answer = post_poses(server.url, [(p.name, p.read_bytes()) for p in paths], top_k=1).json()
    for card, image in zip(cards, answer["images"], strict=True):
        outline = card.find_element(By.CSS_SELECTOR, ".thumb .box")
        assert f"box-{image['box_source']}" in outline.get_attribute("class")
        photo = card.find_element(By.CSS_SELECTOR, ".thumb img")
        width, height = browser.execute_script("return [arguments[0].naturalWidth, arguments[0].naturalHeight]", photo)
        shown, drawn = photo.rect, outline.rect
        x0, y0, x1, y1 = image["box"]
        assert drawn["x"] - shown["x"] == pytest.approx(shown["width"] * x0 / width, abs=1.5)
        assert drawn["y"] - shown["y"] == pytest.approx(shown["height"] * y0 / height, abs=1.5)
        assert drawn["width"] == pytest.approx(shown["width"] * (x1 - x0) / width, abs=1.5)
        assert drawn["height"] == pytest.approx(shown["height"] * (y1 - y0) / height, abs=1.5)


def test_the_page_lists_each_photos_hypotheses_as_the_api_ranks_them(mm_server, browser, photo_files):
    """On a server ranked as the shipped model is (MM), where the discriminator's order is another: the rows
    descend by probability, and they are the API's list, the first (the frustum drawn) its answer."""
    from selenium.webdriver.common.by import By

    folder, names = photo_files
    browser.get(mm_server.url + "/")
    _choose(browser, [folder / n for n in names])
    top_k = browser.find_element(By.ID, "topk")
    top_k.clear()
    top_k.send_keys("8")
    browser.find_element(By.ID, "estimate").click()
    status = browser.find_element(By.ID, "status")
    assert wait_for(lambda: status.text.startswith("Done"), timeout=60), status.text
    answer = post_poses(mm_server.url, [(n, (folder / n).read_bytes()) for n in names], top_k=8).json()
    cards = browser.find_elements(By.CSS_SELECTOR, ".image-card")
    for card, image in zip(cards[1:], answer["images"][1:], strict=True):
        shown = [float(c.text) for c in card.find_elements(By.CSS_SELECTOR, ".hyp-row .prob")]
        discriminator = [float(c.text) for c in card.find_elements(By.CSS_SELECTOR, ".hyp-row .disc")]
        assert shown == sorted(shown, reverse=True)
        assert shown == pytest.approx([h["probability"] for h in image["hypotheses"]], abs=6e-5)
        assert discriminator == pytest.approx([h["discriminator_probability"] for h in image["hypotheses"]], abs=6e-5)
        angle = card.find_elements(By.CSS_SELECTOR, ".hyp-row")[0].text.split()[3]
        expected = np.degrees(np.arccos(np.clip((np.trace(image["hypotheses"][0]["rotation"]) - 1) / 2, -1, 1)))
        assert float(angle.rstrip("°")) == pytest.approx(expected, abs=0.06)
    # The list is MM's, not the discriminator's: some photo's rows do not descend by the discriminator's.
    listed = [[h["discriminator_probability"] for h in image["hypotheses"]] for image in answer["images"][1:]]
    assert any(d != sorted(d, reverse=True) for d in listed)


def test_photos_dropped_on_the_page_are_taken(server, browser, photo_files):
    from selenium.webdriver.common.by import By

    folder, names = photo_files
    browser.get(server.url + "/")
    _choose(browser, [folder / n for n in names[:2]])
    # Move the chosen files into a drop event, as a person dragging them from a file manager would.
    browser.execute_script(
        "const input = document.getElementById('files'), drop = document.getElementById('drop');"
        "const moved = new DataTransfer(); for (const f of input.files) moved.items.add(f);"
        "document.getElementById('clear').click();"
        "drop.dispatchEvent(new DragEvent('drop', {dataTransfer: moved, bubbles: true, cancelable: true}));"
    )
    status = browser.find_element(By.ID, "status")
    assert wait_for(lambda: status.text.startswith("2 photos ready"))
    browser.find_element(By.ID, "estimate").click()
    assert wait_for(lambda: status.text.startswith("Done"), timeout=60), status.text
    assert browser.find_element(By.ID, "scene").get_attribute("data-cameras") == "2"


def test_the_page_shows_the_services_refusal(server, browser, photo_files):
    from selenium.webdriver.common.by import By

    folder, names = photo_files
    browser.get(server.url + "/")
    _choose(browser, [folder / names[0], folder / "broken.jpg"])
    button = browser.find_element(By.ID, "estimate")
    assert wait_for(lambda: button.is_enabled())
    button.click()
    status = browser.find_element(By.ID, "status")
    assert wait_for(lambda: "refused" in status.text, timeout=30), status.text
    assert "unsupported_media_type" in status.text or "invalid_argument" in status.text
    assert "error" in status.get_attribute("class")


def test_the_geometry_switch_is_sent_and_each_photos_inliers_shown(server, browser, photo_files):
    from selenium.webdriver.common.by import By

    pytest.importorskip("cv2")
    folder, names = photo_files
    browser.get(server.url + "/")
    _choose(browser, [folder / "left.png", folder / "right.webp"])  # the motorcycle stereo pair
    switch = browser.find_element(By.ID, "geometry")
    assert not switch.is_selected()  # off by default
    switch.click()
    browser.find_element(By.ID, "estimate").click()
    status = browser.find_element(By.ID, "status")
    assert wait_for(lambda: status.text.startswith("Done"), timeout=60), status.text
    cards = browser.find_elements(By.CSS_SELECTOR, ".image-card")
    assert cards[0].find_elements(By.CSS_SELECTOR, ".inliers") == []  # the reference has no pair
    shown = cards[1].find_element(By.CSS_SELECTOR, ".inliers").text
    assert "inlier matches with photo 0" in shown
    # The count the API gives for the same files (SIFT and poselib's seeded RANSAC are deterministic): the
    # inliers the answer explains, whether the model's veto let the matches guide it or not.
    files = [(name, (folder / name).read_bytes()) for name in ("left.png", "right.webp")]
    answer = post_poses(server.url, files, geometry="on").json()["images"][1]["geometry_inliers"]
    assert int(shown.split()[0]) == answer
    switch.click()  # off again: no counts
    browser.find_element(By.ID, "estimate").click()
    assert wait_for(lambda: status.text.startswith("Done") and not browser.find_elements(By.CSS_SELECTOR, ".inliers"))
