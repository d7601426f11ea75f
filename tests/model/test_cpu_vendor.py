"""The CPU vendor the stage products ask for (``model/cpu_vendor.py``), read from cpuinfo-like texts."""

from pathlib import Path

from robrel_torch.model.cpu_vendor import CPUINFO, cpu_vendor, parse_vendor

AMD = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 25
model name\t: AMD EPYC

processor\t: 1
vendor_id\t: AuthenticAMD
"""
INTEL = "processor\t: 0\nvendor_id\t: GenuineIntel\nmodel name\t: Intel(R) Xeon(R) CPU @ 2.20GHz\n"
ARM = "processor\t: 0\nBogoMIPS\t: 50.00\nCPU implementer\t: 0x41\n"


def test_parse_vendor():
    assert parse_vendor(AMD) == "AuthenticAMD"
    assert parse_vendor(INTEL) == "GenuineIntel"
    assert parse_vendor(ARM) is None  # no vendor_id field
    assert parse_vendor("") is None
    assert parse_vendor("my_vendor_id\t: X\n") is None  # the field name must start the line


def test_cpu_vendor_reads_a_file_and_says_none_without_one(tmp_path: Path):
    f = tmp_path / "cpuinfo"
    f.write_text(INTEL)
    assert cpu_vendor(f) == "GenuineIntel"
    assert cpu_vendor(tmp_path / "missing") is None
    f.write_bytes(b"vendor_id\t: AuthenticAMD\n\xff\xfe\n")  # undecodable bytes elsewhere: still read
    assert cpu_vendor(f) == "AuthenticAMD"


def test_this_machine():
    """Whatever this machine is, the answer is a vendor string or None, the same on every call."""
    v = cpu_vendor()
    assert v == cpu_vendor() and (v is None or (isinstance(v, str) and v))
    if CPUINFO.exists() and "vendor_id" in CPUINFO.read_text(errors="replace"):
        assert v is not None
