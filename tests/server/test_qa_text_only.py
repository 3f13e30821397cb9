"""The QA page puts scene data into the table as text (issue 13, stored XSS): qa.js runs under node
with a minimal DOM whose ``innerHTML`` setter fails the test, on a tag whose agent id is markup."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from prosim.server.app import STATIC_DIR

HARNESS = r"""
// Minimal DOM stand-in: check that renderTags/loadStats put hostile agent ids in as text.
const fs = require("fs");
const created = [];
class El { constructor(tag){ this.tagName=tag; this.children=[]; this.classList={add(){}}; this.dataset={}; this.style={}; this._text=""; created.push(this);}
  appendChild(c){ this.children.push(c); return c; } replaceChildren(){ this.children=[]; } addEventListener(){}
  set textContent(v){ this._text=String(v); } get textContent(){ return this._text; }
  set innerHTML(v){ throw new Error("innerHTML used: "+v); } getContext(){ return new Proxy({}, {get:()=>()=>({})}); } getBoundingClientRect(){ return {width:100,height:100,left:0,top:0}; } querySelector(){ return this.tbody || (this.tbody=new El("tbody")); } }
const els = {};
global.document = { createElement: (t) => new El(t), getElementById: (id) => els[id] || (els[id] = new El("div")),
  querySelector: () => new El("div"), addEventListener(){} };
global.window = global; global.addEventListener = () => {};
global.fetch = async () => ({ ok: true, json: async () => ({}) });
let code = fs.readFileSync(process.argv[2] + "/common.js", "utf8") + "\n" + fs.readFileSync(process.argv[2] + "/qa.js", "utf8");
code = code.replace(/^(init|main|start)\(\);?$/m, "");
try { eval(code + `
qa.scene = { agents: { ids: ["<img src=x onerror=alert(1)>"] }, scenario_id: "s" };
qa.tags = [{ agent: "<img src=x onerror=alert(1)>", tag: "<b>Accelerate</b>", t_start: 0, t_end: 1 }];
qa.info = { verdicts: ["Correct"] }; qa.verdicts = {}; qa.current = 0;
renderTags();
const cells = created.filter(e => e.tagName === "td").map(e => e.textContent);
console.log(JSON.stringify(cells));
`); } catch (e) { console.log("ERR", e.message); }
"""


def test_hostile_agent_id_is_rendered_as_text(tmp_path: Path) -> None:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed (the static check in test_server_guard.py still runs)")
    script = tmp_path / "harness.js"
    script.write_text(HARNESS)
    proc = subprocess.run(
        [node, str(script), str(STATIC_DIR)], capture_output=True, text=True, timeout=60, check=False
    )
    last = proc.stdout.strip().splitlines()[-1]
    assert not last.startswith("ERR"), last
    cells = json.loads(last)
    assert "A_0 <img src=x onerror=alert(1)>" in cells and "<b>Accelerate</b>" in cells
