"""Regenerate docs/mlflow_runs.png and docs/mlflow_noise_chart.png: the README's noise-rate clicks in a real browser.

Not part of the package, and Playwright is not one of its dependencies: install it in a venv of its own and use
the system Chromium (no browser download needed)::

    python3 -m venv /tmp/pw && /tmp/pw/bin/pip install playwright
    python -m edpc_ray.main sweep --config configs/smoke.yaml --grid algorithm=edpc,maddpg \\
        --grid env.noise_rate=0,3,6 --set tracking_uri=sqlite:////tmp/h5/mlflow.db \\
        --set storage_path=/tmp/h5/runs
    .venv/bin/mlflow server --workers 1 --host 127.0.0.1 --port 5077 \\
        --backend-store-uri sqlite:////tmp/h5/mlflow.db &
    /tmp/pw/bin/python docs/mlflow_screenshots.py --url http://127.0.0.1:5077 --experiment smoke

Each step below is one click (or one typed search) that the README describes; a fresh browser profile, so the
UI starts from its defaults (MLflow 3.18). The store should hold one sweep (one parent run).
"""

import argparse
import json
import urllib.parse
import urllib.request
from pathlib import Path

from playwright.sync_api import Page, sync_playwright

WIDTH, HEIGHT, CHART_HEIGHT = 1400, 900, 1030
TABLE_COLUMNS = [("Tags", "algorithm"), ("Tags", "noise_rate"), ("Metrics", "test/mean_reward")]
HIDDEN_COLUMNS = [("Attributes", "Dataset"), ("Attributes", "Source"), ("Attributes", "Models")]
GROUPS = ("Attributes", "Metrics", "Parameters", "Tags")


def experiment_id(url: str, name: str) -> str:
    """The id of experiment `name` on the tracking server at `url` (REST API)."""
    query = urllib.parse.urlencode({"experiment_name": name})
    with urllib.request.urlopen(f"{url}/api/2.0/mlflow/experiments/get-by-name?{query}") as response:
        return json.load(response)["experiment"]["experiment_id"]


def toggle_column(page: Page, group: str, key: str) -> None:
    """In the open "Columns" menu: search `key`, tick (or untick) it under `group` (Tags, Metrics, ...)."""
    page.get_by_placeholder("Search columns").fill(key)
    page.wait_for_timeout(800)
    nodes = page.locator(".du-bois-light-tree-treenode")
    current = None
    for i in range(nodes.count()):
        text = nodes.nth(i).inner_text().strip()
        if text.split(" (")[0] in GROUPS:
            current = text.split(" (")[0]
        elif current == group and text == key:
            nodes.nth(i).locator(".du-bois-light-tree-checkbox").click()
            page.wait_for_timeout(500)
            return
    raise LookupError(f"no column {group}/{key}")


def choose(page: Page, select_index: int, value: str) -> None:
    """In the open "Add new chart" dialog: open its `select_index`-th dropdown, type `value`, pick it."""
    page.locator("[role=dialog] .du-bois-light-select").nth(select_index).click()
    page.keyboard.type(value)
    page.wait_for_timeout(600)
    page.locator(f'.du-bois-light-select-item-option:visible[title="{value}"]').first.click()
    page.wait_for_timeout(600)
    if page.locator(".du-bois-light-select-dropdown:visible").count():  # a multi-select stays open
        page.keyboard.press("Escape")


def add_chart(page: Page, kind: str, choices: list[tuple[int, str]]) -> None:
    """Click "Add chart" in the `test` section, then `kind`, the dropdown choices and "Add chart"."""
    header = page.get_by_test_id("experiment-view-compare-runs-section-header").filter(
        has=page.get_by_text("test", exact=True)
    )
    header.get_by_role("button", name="Add chart").click()
    page.get_by_text(kind, exact=True).click()
    page.wait_for_timeout(1000)
    for index, value in choices:
        choose(page, index, value)
    page.locator("[role=dialog]").get_by_role("button", name="Add chart").click()
    page.wait_for_timeout(1500)


def drag(page: Page, x: float, y: float, dx: float, dy: float) -> None:
    """Press at (x, y), move by (dx, dy) in small steps, release (a resize handle)."""
    page.mouse.move(x, y)
    page.mouse.down()
    for k in range(1, 21):
        page.mouse.move(x + dx * k / 20, y + dy * k / 20)
    page.mouse.up()
    page.wait_for_timeout(800)


def runs_table(page: Page, out: Path) -> None:
    """Expand the sweep's parent run, add the tag and metric columns; screenshot the table."""
    page.locator("button[data-component-id*=runnamecellrenderer]").first.click()  # the "+" left of the parent
    page.get_by_role("button", name="Columns", exact=True).click()
    for group, key in TABLE_COLUMNS + HIDDEN_COLUMNS:
        toggle_column(page, group, key)
    page.keyboard.press("Escape")
    page.wait_for_timeout(1500)
    page.screenshot(path=out, clip={"x": 0, "y": 0, "width": WIDTH, "height": 500})


def noise_chart(page: Page, out: Path) -> None:
    """Chart view: a parallel-coordinates and a scatter chart of test/mean_reward against env.noise_rate."""
    page.set_viewport_size({"width": WIDTH, "height": CHART_HEIGHT})  # two rows of charts
    page.locator("label:has(input[value=CHART])").click()  # the chart icon left of the search box
    page.wait_for_timeout(3000)
    add_chart(page, "Parallel coordinates", [(0, "algorithm"), (0, "env.noise_rate"), (1, "test/mean_reward")])
    add_chart(page, "Scatter chart", [(0, "env.noise_rate"), (1, "test/mean_reward")])
    page.get_by_placeholder("Search metric charts").fill("test/mean_reward")
    page.wait_for_timeout(1500)
    bar = page.locator("div.bar").first.bounding_box()  # the divider between the runs list and the charts
    drag(page, bar["x"] + 1, bar["y"] + 300, 90, 0)
    handle = page.get_by_test_id("draggable-card-resize-handle").first.bounding_box()
    drag(page, handle["x"] + 8, handle["y"] + 8, 250, 0)  # two charts a row instead of three
    page.wait_for_timeout(1500)
    page.screenshot(path=out, clip={"x": 0, "y": 0, "width": WIDTH, "height": CHART_HEIGHT})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default="http://127.0.0.1:5000", help="the MLflow tracking server")
    parser.add_argument("--experiment", default="smoke", help="experiment name (the config's `name`)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent, help="where the PNGs go")
    parser.add_argument("--chromium", default="/usr/bin/chromium", help="the browser executable")
    args = parser.parse_args()
    exp = experiment_id(args.url, args.experiment)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=args.chromium, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": WIDTH, "height": HEIGHT})
        page.set_default_timeout(60_000)
        page.goto(f"{args.url}/#/experiments/{exp}/runs?workflowType=machine_learning")  # = "Model training"
        page.get_by_role("button", name="Columns", exact=True).wait_for()
        page.wait_for_timeout(3000)
        if page.get_by_text("MLflow Assistant").count():
            page.get_by_role("button", name="Close").click()  # the assistant panel a fresh profile opens
        runs_table(page, args.out / "mlflow_runs.png")
        noise_chart(page, args.out / "mlflow_noise_chart.png")
        browser.close()


if __name__ == "__main__":
    main()
