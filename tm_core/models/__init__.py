"""The analytic layered models, each mapping ``(stack, cos_theta_i) -> Lobes``.

``tmx`` (the default: ``ordinates`` energies, a four-class lobe split), ``tm6`` (the six-flux
transfer-matrix model of Randrianandrasana et al. 2021, on the operator algebra of ``transfer``)
and ``belcour`` (Belcour 2018). The registry that names them is :data:`tm_core.api.MODELS`.
"""
