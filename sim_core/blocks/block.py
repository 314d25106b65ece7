"""What every plant block shares: its state record `s` and constants record `k`.

A block's physics are `@kernel_function`s of its module that take (s, k, inputs...); the
block object builds the records from its parameters and offers the same physics as methods
for tests and tools. Each state field reads and writes as an attribute of the block
(`vehicle.speed_mps` is `vehicle.s.speed_mps`), as a plain float.
"""

from __future__ import annotations

from ..kernel import RecordSpec, TableBank


class Block:
    state_spec: RecordSpec
    constants_spec: RecordSpec

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        for name in cls.state_spec.fields:
            if name not in cls.__dict__:
                setattr(cls, name, _state_property(name))

    def __init__(self, compiled: bool = False, bank: TableBank | None = None):
        """`compiled`: records the compiled kernel can take. `bank`: the model's table bank
        (a block built alone keeps its own)."""
        self.compiled = compiled
        self.s = self.state_spec.new(compiled)
        self.k = self.constants_spec.new(compiled)
        self.bank = bank if bank is not None else TableBank()

    @property
    def tables(self):
        """The bank in the form the kernel reads: the list itself (interpreted kernel)."""
        return self.bank.values


def _state_property(name: str) -> property:
    def get(self):
        return float(getattr(self.s, name))

    def put(self, value):
        setattr(self.s, name, value)

    return property(get, put, doc=f"state field {name}")
