"""docs/architecture.md's data-flow section is the pipeline's declarations, printed: it must
not drift from them (issue 13: the frame drawn as data flowing through declared state)."""
import re
from pathlib import Path

from hetflow import pipeline

DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"


def test_architecture_doc_shows_the_declared_data_flow():
    text = DOC.read_text()
    m = re.search(r"<!-- data-flow:begin -->\n(.*?)\n<!-- data-flow:end -->", text, re.S)
    assert m, "docs/architecture.md lost its data-flow markers"
    want = pipeline.data_flow_markdown() + "\n\n" + pipeline.consumers_markdown()
    assert m.group(1) == want, ("docs/architecture.md's data flow is stale: paste "
                                "pipeline.data_flow_markdown() and consumers_markdown()")


def test_every_read_has_a_producer_or_is_state():
    """Each column a system reads is written earlier in the step or is State/Model-built
    (rows the step does not produce: body pose and control, rigid offsets, static
    particles), so the order of the list is the order of the data."""
    systems = pipeline.rigid_pipeline()
    produced = set()
    state_tables = {"body", "rigid_particle", "static_particle", "static_grid", "fluid"}
    for s in systems:
        for col in s.reads:
            assert col in produced or col.split(".")[0] in state_tables, (s.name, col)
        produced |= set(s.writes)
