"""The failures the fuzz tests found in readers that others are changing, each a strict xfail until fixed.

None at present: issue 25 fixed every one found so far (a YAML scalar PyYAML cannot build, a JSON
integer past Python's digit limit, a YAML alias bomb, a key or fingerprint with a line break, a
manifest nested past the recursion limit); the documents that found them are fuzzed in every
reader as plain cases (``tests.fuzz.documents``: ``YAML_CRASHERS``, ``json_crash_params``,
``alias_bomb``, ``edge_cases``).

A new one gets one reason here, shared by the tests of every reader it affects, as a strict xfail
(``pytest.mark.xfail(strict=True, reason=...)``, or ``edge_case_params``' ``known_failures``): when
the reader is fixed the xfail turns into an XPASS, which fails the run, and the mark comes off.
"""

from __future__ import annotations
