"""MAGIC's options are written once (magicgnn.nn.magic_options): the policy, the TorchRL module,
BenchMARL's MagicConfig and its yaml take their fields from there."""
import dataclasses
import inspect
import os
import warnings

import pytest

import magicgnn.integrations
from magicgnn.nn.comm_stack import round_defaults
from magicgnn.nn.magic_options import CommOptions, MagicCommOptions, MagicOptions, defaults
from magicgnn.policies.magic import MAGIC

YAML_PATH = os.path.join(os.path.dirname(magicgnn.integrations.__file__), "conf", "model",
                         "layers", "magic.yaml")
# BenchMARL's own fields of MagicConfig, with their defaults (not options of MagicComm)
TOPOLOGY = {"topology": "full", "edge_radius": None, "position_key": None,
            "exclude_pos_from_node_features": False}


def shipped_yaml() -> dict:
    yaml = pytest.importorskip("yaml")
    with open(YAML_PATH) as f:
        return yaml.safe_load(f)


def written_out(cls) -> dict:
    """``cls``'s defaults as the yaml writes them: heads and graphs spelled out per round."""
    d = defaults(cls)
    heads, graphs = round_defaults(d["rounds"], d["heads"], d["graphs"])
    return {**d, "heads": list(heads), "graphs": list(graphs)}


def test_every_option_has_a_default_and_a_doc():
    for cls in (CommOptions, MagicOptions, MagicCommOptions):
        for f in dataclasses.fields(cls):
            assert f.default is not dataclasses.MISSING, f.name
            doc = f.metadata.get("doc", "")
            assert doc and "\n" not in doc, f.name


def test_the_yaml_has_exactly_the_options_with_their_defaults():
    shipped = shipped_yaml()
    assert shipped.pop("name") == "magic"
    assert shipped == {**written_out(MagicCommOptions), **TOPOLOGY}


def test_the_policy_and_the_module_take_the_options_fields():
    policy = inspect.signature(MAGIC).parameters
    assert list(policy)[2:] == [f.name for f in dataclasses.fields(MagicOptions)]
    assert {k: policy[k].default for k in list(policy)[2:]} == defaults(MagicOptions)
    torchrl = pytest.importorskip("magicgnn.integrations.torchrl")
    module = inspect.signature(torchrl.MagicComm).parameters
    assert defaults(MagicCommOptions).items() <= {k: p.default for k, p in module.items()}.items()


def test_an_unknown_option_names_the_constructor():
    with pytest.raises(TypeError, match=r"MAGIC\(\) got an unexpected keyword argument 'hiden_size'"):
        MAGIC(6, 4, hiden_size=8)


def test_benchmarl_config_fields_are_the_yaml_keys():
    pytest.importorskip("benchmarl")
    from magicgnn.integrations import benchmarl as magic_bm

    config = magic_bm.MagicConfig()
    shipped = shipped_yaml()
    shipped.pop("name")
    assert sorted(f.name for f in dataclasses.fields(config)) == sorted(shipped)
    assert written_out(magic_bm.MagicConfig) == shipped


def test_benchmarl_magic_is_a_deprecated_alias():
    pytest.importorskip("benchmarl")
    from magicgnn.integrations import benchmarl as magic_bm

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert magic_bm.Magic is magic_bm.MagicModel
    assert [w.category for w in caught] == [DeprecationWarning]
    with pytest.raises(AttributeError):
        magic_bm.NoSuchModel
