"""Open3D imported without its Plotly/Dash viewer stack; the viewer still works on demand."""

from __future__ import annotations

import subprocess
import sys
import textwrap


def test_open3d_without_dash_and_its_plotly_viewer_on_demand() -> None:
    code = textwrap.dedent(
        """
        import sys
        from perception import open3d_import

        open3d_import.install()
        import numpy as np
        import open3d as o3d

        assert "dash" not in sys.modules and "plotly" not in sys.modules, "viewer imported"
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.rand(20, 3)))
        fig = o3d.visualization.get_plotly_fig([pc])  # the real function, loaded now
        assert type(fig).__name__ == "Figure" and len(fig.data) == 1
        assert "plotly" in sys.modules
        open3d_import.install()  # after Open3D: nothing to do
        print("ok")
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=False
    )
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]
