"""Adapters to environment libraries that are torch-native, so that they cannot live in
``magicgnn.envs`` (numpy only, ``tests/test_layering.py``).

* :mod:`magicgnn.integrations.vmas`: VMAS scenarios as batched envs whose observations and
  rewards stay torch tensors on the simulator's device (``magicgnn.envs.from_vmas`` and
  ``magicgnn.envs.make("vmas:SCENARIO")`` are its lazy entry points).
* :mod:`magicgnn.integrations.torchrl`: the communication stack (encoder, ``CommStack``, head)
  as a TorchRL / tensordict module; :mod:`magicgnn.integrations.benchmarl`: ``MagicConfig``,
  the same as a BenchMARL model (``pip install "magicgnn[benchmarl]"``, docs/integrations.md).

Layering: an environment adapter (vmas) may import torch, its library and ``magicgnn.envs``
(the contract), never the trainer, the policies or the layers; the trainer reaches it only
through the env contract. A model integration (torchrl, benchmarl) may import torch, its
libraries and the layers (``magicgnn.nn``), never the trainer, the policies, the envs or the
command line. Each module is imported on first use, so that ``import magicgnn.integrations`` needs
none of the libraries.
"""
