import pytest
import torch

from surfacenet_addon.errors import WeightsError
from surfacenet_addon.network.surfacenet import SurfaceNet, SurfaceNetConfig
from surfacenet_addon.network.weights import load_weights, save_weights


def test_round_trip_fp16(tmp_path):
    torch.manual_seed(0)
    net = SurfaceNet(SurfaceNetConfig(width=0.25))
    path = str(tmp_path / "w.pt")
    save_weights(path, net, meta={"steps": 3})
    loaded, meta = load_weights(path)
    assert meta == {"steps": 3}
    assert loaded.config == net.config
    for (k, a), (_, b) in zip(net.state_dict().items(), loaded.state_dict().items()):
        if a.is_floating_point():
            torch.testing.assert_close(b, a.half().float(), rtol=0, atol=0, msg=k)
    assert not loaded.training
    # weights_only loading: the file holds plain tensors and values only.
    torch.load(path, weights_only=True)


def test_missing_corrupt_and_mismatched(tmp_path):
    with pytest.raises(WeightsError, match="not found"):
        load_weights(str(tmp_path / "nope.pt"))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"this is not a torch file")
    with pytest.raises(WeightsError, match="corrupt"):
        load_weights(str(bad))
    good = str(tmp_path / "good.pt")
    save_weights(good, SurfaceNet(SurfaceNetConfig(width=0.25)))
    blob = torch.load(good, weights_only=True)
    blob["config"]["width"] = 0.5
    torch.save(blob, str(tmp_path / "mismatch.pt"))
    with pytest.raises(WeightsError, match="do not fit"):
        load_weights(str(tmp_path / "mismatch.pt"))
    torch.save({"something": 1}, str(tmp_path / "other.pt"))
    with pytest.raises(WeightsError, match="not a SurfaceNet"):
        load_weights(str(tmp_path / "other.pt"))
    truncated = tmp_path / "trunc.pt"
    truncated.write_bytes(open(good, "rb").read()[:1000])
    with pytest.raises(WeightsError, match="corrupt"):
        load_weights(str(truncated))
