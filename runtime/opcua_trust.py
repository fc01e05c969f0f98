"""The OPC UA server's trust list of client application certificates.

``interfaces.opcua.trust_list`` (:class:`TrustListSchema`): ``trusted``, a folder of DER or PEM
certificates (``*.der``, ``*.pem``, ``*.crt``, ``*.cer``; a PEM file may hold several) whose
holders may open a signed or encrypted secure channel, and ``rejected``, where the server
writes every client certificate it refused (``<common name> [<SHA-1 thumbprint>].der``, as
other OPC UA servers keep them) so that an administrator can move it to ``trusted``. The
folder is read again whenever its listing changes: no restart is needed. The certificates of
``certificate_users`` are trusted implicitly.

A certificate is trusted when it is one of those (the same DER bytes) and within its validity
period now. Certificates are not trusted through an issuer: put the client's own certificate
in ``trusted``.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
from collections.abc import Iterable
from datetime import datetime, timezone
from pathlib import Path

from runtime.interfaces import InterfaceSchema

log = logging.getLogger("runtime.opcua")

__all__ = ["TrustList", "TrustListSchema"]

_SUFFIXES = (".der", ".pem", ".crt", ".cer")


class TrustListSchema(InterfaceSchema):
    """``interfaces.opcua.trust_list``: folders relative to the file holding them."""

    trusted: str
    rejected: str | None = None


def thumbprint(der: bytes) -> str:
    """The SHA-1 thumbprint of a DER certificate (hex), as OPC UA names certificates."""
    return hashlib.sha1(der).hexdigest()


def _load_file(path: Path) -> list[bytes]:
    """The DER certificates in a DER or PEM file."""
    from cryptography import x509
    from cryptography.hazmat.primitives.serialization import Encoding
    data = path.read_bytes()
    if b"-----BEGIN CERTIFICATE-----" in data:
        return [c.public_bytes(Encoding.DER) for c in x509.load_pem_x509_certificates(data)]
    return [x509.load_der_x509_certificate(data).public_bytes(Encoding.DER)]


class TrustList:
    """Which client certificates may open a signed channel (see the module docstring).

    Args:
        trusted: the folder of trusted certificates (``None``: only ``implicit``).
        rejected: the folder refused certificates are written to (``None``: not kept).
        implicit: DER certificates trusted besides the folder's (``certificate_users``).
        max_rejected: at most this many files are kept in ``rejected`` (a client making new
            certificates cannot fill the disk); further refusals are logged only.
    """

    def __init__(self, trusted: str | os.PathLike | None = None,
                 rejected: str | os.PathLike | None = None, implicit: Iterable[bytes] = (),
                 max_rejected: int = 100):
        self.trusted = Path(trusted) if trusted is not None else None
        self.rejected = Path(rejected) if rejected is not None else None
        self.implicit = frozenset(implicit)
        self.max_rejected = max_rejected
        self._listing: frozenset | None = None
        self._folder: frozenset[bytes] = frozenset()
        for d in (self.trusted, self.rejected):
            if d is not None and not d.is_dir():
                raise FileNotFoundError(f"trust list folder {d} does not exist")
        self._reload()

    def _reload(self) -> None:
        """Read ``trusted`` again if its listing (names, sizes, mtimes) changed."""
        if self.trusted is None:
            return
        try:
            entries = [e for e in os.scandir(self.trusted)
                       if e.is_file() and e.name.lower().endswith(_SUFFIXES)]
            listing = frozenset((e.name, e.stat().st_size, e.stat().st_mtime_ns)
                                for e in entries)
        except OSError as exc:
            log.error("trust list %s: %s (keeping the previous certificates)", self.trusted, exc)
            return
        if listing == self._listing:
            return
        certs = set()
        for e in entries:
            try:
                certs.update(_load_file(Path(e.path)))
            except (OSError, ValueError) as exc:
                log.error("trust list: %s is no certificate: %s", e.path, exc)
        self._folder, self._listing = frozenset(certs), listing
        log.info("trust list %s: %d certificate(s)", self.trusted, len(certs))

    def check(self, der: bytes | None) -> str | None:
        """``None`` when the DER certificate ``der`` is trusted, else the name of the OPC UA
        status code refusing it: ``BadCertificateInvalid`` (none, or not a certificate),
        ``BadCertificateUntrusted``, ``BadCertificateTimeInvalid`` (trusted but not valid
        now)."""
        from cryptography import x509
        if not der:
            return "BadCertificateInvalid"
        try:
            cert = x509.load_der_x509_certificate(der)
        except ValueError:
            return "BadCertificateInvalid"
        self._reload()
        if der not in self.implicit and der not in self._folder:
            return "BadCertificateUntrusted"
        now = datetime.now(timezone.utc)
        if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
            return "BadCertificateTimeInvalid"
        return None

    def reject(self, der: bytes) -> Path | None:
        """Keep a refused certificate in ``rejected`` (once; the file's path, or ``None`` when
        not kept)."""
        if self.rejected is None or not der:
            return None
        path = self.rejected / f"{_common_name(der)} [{thumbprint(der)}].der"
        try:
            if path.exists():
                return path
            if sum(1 for _ in self.rejected.iterdir()) >= self.max_rejected:
                log.warning("trust list: %s holds %d files; certificate %s not kept",
                            self.rejected, self.max_rejected, thumbprint(der))
                return None
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_bytes(der)
            os.replace(tmp, path)
        except OSError as exc:
            log.error("trust list: cannot write %s: %s", path, exc)
            return None
        return path


def _common_name(der: bytes) -> str:
    """The certificate's subject common name, made safe for a file name."""
    from cryptography import x509
    try:
        names = x509.load_der_x509_certificate(der).subject.get_attributes_for_oid(
            x509.NameOID.COMMON_NAME)
        name = str(names[0].value) if names else "certificate"
    except (ValueError, IndexError):
        name = "certificate"
    return re.sub(r"[^A-Za-z0-9._ -]", "_", name)[:64] or "certificate"
