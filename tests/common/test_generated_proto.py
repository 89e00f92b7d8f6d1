"""The committed *_pb2.py are exactly what the committed .proto files generate."""

from services.common.protogen import PROTO_DIR, generate, proto_files


def test_generated_python_is_up_to_date(tmp_path):
    written = generate(tmp_path)
    assert {p.name for p in written} == {f.stem + "_pb2.py" for f in proto_files()}
    for fresh in written:
        committed = PROTO_DIR / fresh.name
        assert committed.exists(), f"{committed} missing: run python -m services.common.protogen"
        assert committed.read_text() == fresh.read_text(), (
            f"{committed.name} is stale: run python -m services.common.protogen")
