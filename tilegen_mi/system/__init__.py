"""The machine the package runs on: CPU capability and the precision chosen for it (:mod:`.cpu`).

LLVM discovery for Dr.Jit, done before Dr.Jit is first imported (:mod:`.llvm`).
Mitsuba variant choice and initialisation, LLVM discovery first (:mod:`.backend`).
Host memory this process can still allocate (:mod:`.memory`).
torch's OpenMP wait policy, set before torch loads (:mod:`.threads`).
"""
