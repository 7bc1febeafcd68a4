import subprocess
import sys

from tests.conftest import REPO


def test_service_never_imports_training_or_torch():
    code = (
        "import sys, service.api.app, service.batch, service.client, service.cli, service.pipeline;"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'training', 'onnx', 'trimesh'));"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
