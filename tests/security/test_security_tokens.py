"""The station's secrets (issue 12 item 3): the token policy's one home (daemon/secrets.py) as station.toml meets it,
and the host's keys file."""

import os

import pytest

from stripeline.edge.daemon.config import ConfigError, StationConfig
from stripeline.edge.daemon.secrets import check_token
from stripeline.proto.signing import SecretError, load_keys

GOOD = "0123456789abcdef-long"
KEY = "00112233445566778899aabbccddeeff"


def write(tmp_path, zenoh_lines, mode=0o600, name="station.toml"):
    path = tmp_path / name
    path.write_text('station = "tok1"\n[zenoh]\n' + "\n".join(zenoh_lines) + "\n")
    path.chmod(mode)
    return path


def test_the_example_placeholder_and_short_tokens_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="placeholder"):
        StationConfig.load(write(tmp_path, ['token = "change-me-to-a-long-secret"']))
    with pytest.raises(ConfigError, match="8 characters, under the 16"):
        StationConfig.load(write(tmp_path, ['token = "12345678"']))
    with pytest.raises(ConfigError, match="15 characters, under the 16"):
        StationConfig.from_dict({"station": "tok1", "zenoh": {"token": "x" * 15}})
    with pytest.raises(ConfigError, match="missing"):
        StationConfig.from_dict({"station": "tok1", "zenoh": {}})
    assert StationConfig.load(write(tmp_path, [f'token = "{GOOD}"'])).token == GOOD
    # the strength is a setting (zenoh.min_token_length, default 16), never under 8
    assert StationConfig.load(write(tmp_path, ['token = "x123456789abcdefghij"', "min_token_length = 20"])).token
    with pytest.raises(ConfigError, match="under the 24"):
        StationConfig.load(write(tmp_path, [f'token = "{GOOD}"', "min_token_length = 24"]))
    with pytest.raises(ConfigError, match="min_token_length"):
        StationConfig.load(write(tmp_path, ['token = "1234567"', "min_token_length = 4"]))
    for bad in (None, 12345678901234567, "tab\there-0123456789"):
        with pytest.raises(SecretError):
            check_token(bad)


@pytest.mark.skipif(os.name != "posix", reason="POSIX permissions")
def test_a_token_in_a_station_toml_others_can_read_is_refused(tmp_path):
    for mode in (0o644, 0o640, 0o604):
        path = write(tmp_path, [f'token = "{GOOD}"'], mode=mode)
        with pytest.raises(ConfigError, match=f"readable by others \\(mode 0{mode:o}\\).*chmod 600"):
            StationConfig.load(path)
    # the token in its own private file: the station.toml may then be world-readable
    (tmp_path / "token").write_text(GOOD + "\n")
    (tmp_path / "token").chmod(0o600)
    cfg = StationConfig.load(write(tmp_path, ['token_file = "token"'], mode=0o644))
    assert cfg.token == GOOD and "token" not in cfg.public() and GOOD not in repr(cfg.public())
    (tmp_path / "token").chmod(0o644)
    with pytest.raises(ConfigError, match="token_file.*readable by others"):
        StationConfig.load(write(tmp_path, ['token_file = "token"'], mode=0o644))
    with pytest.raises(ConfigError, match="cannot be read"):
        StationConfig.load(write(tmp_path, ['token_file = "missing"'], mode=0o644))
    with pytest.raises(ConfigError, match="not both"):
        StationConfig.load(write(tmp_path, [f'token = "{GOOD}"', 'token_file = "token"']))


def test_the_signing_key_is_read_checked_and_never_published(tmp_path):
    cfg = StationConfig.load(write(tmp_path, [f'token = "{GOOD}"', f'key = "{KEY}"']))
    assert cfg.key == bytes.fromhex(KEY)
    assert "key" not in cfg.public() and KEY not in repr(cfg.public())
    with pytest.raises(ConfigError, match="16 needed"):
        StationConfig.load(write(tmp_path, [f'token = "{GOOD}"', 'key = "0011"']))
    with pytest.raises(ConfigError, match="not hex"):
        StationConfig.load(write(tmp_path, [f'token = "{GOOD}"', 'key = "not-hex-at-all-not-hex-at-all-00"']))
    assert StationConfig.load(write(tmp_path, [f'token = "{GOOD}"'])).key is None


@pytest.mark.skipif(os.name != "posix", reason="POSIX permissions")
def test_the_hosts_keys_file(tmp_path):
    path = tmp_path / "keys.toml"
    path.write_text(f'[keys]\nline1 = "{KEY}"\n')
    path.chmod(0o644)
    with pytest.raises(SecretError, match="chmod 600"):
        load_keys(path)
    path.chmod(0o600)
    assert load_keys(path) == {"line1": bytes.fromhex(KEY)}
    for text, what in ((f'[keys]\n"a*" = "{KEY}"\n', "station id"), ('[keys]\nline1 = "00"\n', "16 needed"),
                       ("keys = 3\n", r"\[keys\]"), ("[keys\n", "not TOML")):
        path.write_text(text)
        with pytest.raises(SecretError, match=what):
            load_keys(path)
