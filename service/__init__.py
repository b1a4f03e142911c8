"""The front ends of layertm: the ``layertm`` command line and the HTTP service.

Both stand on one operations layer and one stack schema, so a stack file and a request body are
validated by the same rules and answered with the same JSON:

* :mod:`service.schema`: the stack format (pydantic) and its error messages;
* :mod:`service.operations`: request -> result functions and the shared defaults;
* :mod:`service.pictures`: the preview renderer and the lobe plots the operations draw with;
* :mod:`service.cli` and :mod:`service.commands`: the command line;
* :mod:`service.app`, :mod:`service.routes`, :mod:`service.http_errors`,
  :mod:`service.settings`, :mod:`service.metrics`: the HTTP service;
* :mod:`service.report` and :mod:`service.validation`: the validation harness against the Monte
  Carlo reference.
"""
