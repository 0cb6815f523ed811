"""A leg bus's receive path as compiled kernels over preallocated state rows (one row per node).

`accept_rows` runs a poll's TPDOs through the checks of `hal.health.RxStream.accept_reference`
(length, CRC, counter, sequence, freshness, DBC range, rate; module doc of hal/health.py), in
arrival order, and, at the end of the poll, the accounting of `RxStream.end_cycle` and of
`hal.rx._BusRx._end_cycle` (timeouts, heartbeat loss, the bus's health). `read_rows` is
`StrutEncoder.read` / `StrutForceSensor.read` with their audit. The Python receivers stay the
reference (`LegBusRx(..., compiled=False)`); the tests hold these to them on seeded corpora of
good and bad frames, reading for reading and counter for counter.

Layouts (columns):
- `st` int64 (nodes, ST_N): the stream of each node (its counter reference, stamp, flags);
- `hst` int64 (nodes, len(COL_NAMES)): the health fields of each node (`hal.health.NodeHealthRow`);
- `vals` float64 (nodes, signals): the last accepted payload (zeros before the first);
- `ic` int64 (R_SIG + signals, 256): the constants (`pack_constants`), among them per signal
  `sigi`: start, mask, sign bit, modulus, raw min, raw max;
- `sigf` float64 (signals, 3): scale, offset, rate limit (units/s; NaN = none).
The arguments are few and packed: numba's dispatch costs ~0.2 µs per argument.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hal.jit import inlined, kernel

# columns of `st`
ST_LAST, ST_T, ST_FRESH, ST_HAS_DATA, ST_OK, ST_BAD, ST_MISSED, ST_TIMED_OUT = range(8)
ST_N = 8
# columns of `sigi` and `sigf`
SI_START, SI_MASK, SI_SIGN, SI_MOD, SI_MIN, SI_MAX = range(6)
SF_SCALE, SF_OFFSET, SF_RATE = range(3)
# columns of `hst`: the reject reasons first, in hal.health.REJECT_REASONS order (a reject
# stores its index in `last_reject`, -1 = none yet)
(C_LENGTH, C_CRC, C_OUT_OF_RANGE, C_REPEATED, C_SKIPPED, C_LATE, C_EARLY, C_IMPLAUSIBLE,
 C_LAST_REJECT, C_FRAMES_OK, C_TIMEOUTS, C_TIMED_OUT, C_MISSED, C_NMT, C_NMT_OP, C_HB_T,
 C_HB_LOST, C_HB_TIMEOUTS, C_EMCY_ACTIVE) = range(19)
COL_NAMES = (
    "length", "crc", "out_of_range", "repeated", "skipped", "late", "early", "implausible",
    "last_reject", "frames_ok", "timeouts", "timed_out", "missed_cycles", "nmt_state",
    "nmt_operational", "hb_t_ns", "hb_lost", "hb_timeouts", "emcy_active",
)  # fmt: skip
# entries of `par`
(P_DLC, P_CRC_BYTE, P_CTR_SHIFT, P_MAX_DELTA, P_LATE_NS, P_TIMEOUT, P_HB_TIMEOUT,
 P_MODULO) = range(8)
P_N = 8
# rows of the constants `ic` (int64, 256 wide): the CRC table, `par`, the nodes' CRC seeds,
# then one row per payload signal (`sigi`'s columns)
R_TABLE, R_PAR, R_SEEDS, R_SIG = range(4)


def signal_layout(specs: Sequence, rates: Sequence[float | None]) -> tuple[np.ndarray, np.ndarray]:
    """`sigi`, `sigf` of payload signals `specs` (hal.spec signals) with rate limits `rates`."""
    sigi = np.zeros((len(specs), 6), dtype=np.int64)
    sigf = np.zeros((len(specs), 3))
    for j, (s, rate) in enumerate(zip(specs, rates, strict=True)):
        sigi[j, SI_START], sigi[j, SI_MASK] = s.start, (1 << s.length) - 1
        sigi[j, SI_SIGN] = 1 << (s.length - 1) if s.signed else 0
        sigi[j, SI_MOD], sigi[j, SI_MIN], sigi[j, SI_MAX] = 1 << s.length, s.raw_min, s.raw_max
        sigf[j, SF_SCALE], sigf[j, SF_OFFSET] = s.scale, s.offset
        sigf[j, SF_RATE] = np.nan if rate is None else rate
    return sigi, sigf


def pack_constants(par: np.ndarray, seeds: np.ndarray, sigi: np.ndarray,
                   table: Sequence[int]) -> np.ndarray:
    """`ic` from the parameters `par` (P_* entries), per-node CRC seeds, `sigi`, the CRC table."""
    ic = np.zeros((R_SIG + sigi.shape[0], 256), dtype=np.int64)
    ic[R_TABLE, : len(table)] = table
    ic[R_PAR, : len(par)] = par
    ic[R_SEEDS, : len(seeds)] = seeds
    ic[R_SIG:, : sigi.shape[1]] = sigi
    return ic


@inlined
def _reject(hst, st, row, reason):
    hst[row, reason] += 1
    hst[row, C_LAST_REJECT] = reason
    st[row, ST_OK] = 0


@kernel
def accept_rows(n, ts, fr, now_ns, flags, st, hst, vals, ic, sigf):
    """Check frames 0..n-1 (stamp `ts` s; `fr` rows: the payload as a little-endian integer
    (int64 bits), node row << 8 | length); with `flags` bit 0, then account the poll at
    `now_ns` (bit 1: the controller is neither bus-off nor error-passive). Returns 1 if the bus
    is healthy after the poll (only meaningful with bit 0)."""
    table, par, seeds, sigi = ic[R_TABLE], ic[R_PAR], ic[R_SEEDS], ic[R_SIG:]
    dlc = par[P_DLC]
    crc_byte = par[P_CRC_BYTE]
    late_ns = par[P_LATE_NS]
    nsig = sigf.shape[0]
    for k in range(n):
        meta = fr[1, k]
        row = meta >> 8
        if (meta & 255) != dlc:
            _reject(hst, st, row, C_LENGTH)
            continue
        v = np.uint64(fr[0, k])
        crc = seeds[row]
        for b in range(dlc):
            if b != crc_byte:
                crc = table[crc ^ np.int64((v >> np.uint64(8 * b)) & np.uint64(255))]
        if np.int64((v >> np.uint64(8 * crc_byte)) & np.uint64(255)) != crc:
            _reject(hst, st, row, C_CRC)
            continue
        counter = np.int64((v >> np.uint64(par[P_CTR_SHIFT])) & np.uint64(15))
        if counter > 14:
            _reject(hst, st, row, C_OUT_OF_RANGE)
            continue
        last = st[row, ST_LAST]
        st[row, ST_LAST] = counter
        if last >= 0:
            delta = (counter - last) % par[P_MODULO]
            if delta == 0:
                st[row, ST_LAST] = last
                _reject(hst, st, row, C_REPEATED)
                continue
            if delta > par[P_MAX_DELTA]:
                _reject(hst, st, row, C_SKIPPED)
                continue
        t = np.int64(np.rint(ts[k] * 1e9))  # Python's round: half to even
        if t > now_ns:
            _reject(hst, st, row, C_EARLY)
            continue
        if now_ns - t > late_ns:
            _reject(hst, st, row, C_LATE)
            continue
        bad = 0
        for j in range(nsig):
            r = np.int64((v >> np.uint64(sigi[j, SI_START])) & np.uint64(sigi[j, SI_MASK]))
            if r & sigi[j, SI_SIGN]:
                r -= sigi[j, SI_MOD]
            if not sigi[j, SI_MIN] <= r <= sigi[j, SI_MAX]:
                bad |= 1 << j
        st[row, ST_BAD] = bad
        if bad:
            _reject(hst, st, row, C_OUT_OF_RANGE)
            continue
        implausible = False
        if st[row, ST_HAS_DATA]:
            dt_s = (t - st[row, ST_T]) * 1e-9
            for j in range(nsig):
                lim = sigf[j, SF_RATE]
                if not np.isnan(lim) and abs(_value(v, sigi, sigf, j) - vals[row, j]) > lim * dt_s:
                    implausible = True
                    break
        if implausible:
            _reject(hst, st, row, C_IMPLAUSIBLE)
            continue
        for j in range(nsig):
            vals[row, j] = _value(v, sigi, sigf, j)
        st[row, ST_T] = t
        st[row, ST_HAS_DATA] = 1
        st[row, ST_OK] = 1
        st[row, ST_FRESH] = 1
        hst[row, C_FRAMES_OK] += 1
    if not flags & 1:
        return 0
    healthy = (flags & 2) != 0
    for row in range(st.shape[0]):
        if st[row, ST_FRESH]:
            st[row, ST_FRESH] = 0
            st[row, ST_MISSED] = 0
            st[row, ST_TIMED_OUT] = 0
        else:
            st[row, ST_MISSED] += 1
            if st[row, ST_MISSED] >= par[P_TIMEOUT] and not st[row, ST_TIMED_OUT]:
                st[row, ST_TIMED_OUT] = 1
                st[row, ST_OK] = 0
                st[row, ST_HAS_DATA] = 0  # no rate reference across a timeout
                hst[row, C_TIMEOUTS] += 1
                st[row, ST_LAST] = -1  # the next frame resynchronises
        hst[row, C_TIMED_OUT] = st[row, ST_TIMED_OUT]
        hst[row, C_MISSED] = st[row, ST_MISSED]
        hb_t = hst[row, C_HB_T]
        if hb_t >= 0 and not hst[row, C_HB_LOST] and now_ns - hb_t > par[P_HB_TIMEOUT]:
            hst[row, C_HB_LOST] = 1
            hst[row, C_HB_TIMEOUTS] += 1
        if healthy and not (
            hst[row, C_FRAMES_OK] > 0
            and not hst[row, C_TIMED_OUT]
            and hst[row, C_NMT] == hst[row, C_NMT_OP]
            and not hst[row, C_HB_LOST]
            and not hst[row, C_EMCY_ACTIVE]
        ):
            healthy = False
    return 1 if healthy else 0


@kernel
def _value(v, sigi, sigf, j):
    """Physical value of payload signal j of payload integer v (the DBC's linear conversion)."""
    r = np.int64((v >> np.uint64(sigi[j, SI_START])) & np.uint64(sigi[j, SI_MASK]))
    if r & sigi[j, SI_SIGN]:
        r -= sigi[j, SI_MOD]
    x = r * sigf[j, SF_SCALE]
    off = sigf[j, SF_OFFSET]
    return x + off if off != 0.0 else x  # as the generated decoder: no "+ 0.0" (keeps -0.0)


@kernel
def read_rows(now_ns, late_ns, st, vals, idx, limits, out, times, valid):
    """Signals `idx` of every node into the rows of `out` (k, nodes), stamps and ages into
    `times` (2, nodes), `valid` = accepted, not timed out, not older than `late_ns`. Returns
    the readings handed out as valid that the audit (DBC range `limits` (k, 2), age) finds
    invalid."""
    served_invalid = 0
    for i in range(st.shape[0]):
        t = st[i, ST_T]
        age = now_ns - t
        times[0, i] = t
        times[1, i] = age
        ok = st[i, ST_OK] != 0 and age <= late_ns
        valid[i] = ok
        inside = 0 <= age <= late_ns
        for q in range(idx.shape[0]):
            x = vals[i, idx[q]]
            out[q, i] = x
            if not limits[q, 0] <= x <= limits[q, 1]:
                inside = False
        if ok and not inside:
            served_invalid += 1
    return served_invalid


@kernel
def read_legs(now_ns, late_ns, st, vals, idx, limits, readings, times, valid, both, ok, served):
    """Every leg receiver's encoder and load-cell readings in one call: `read_rows` twice per
    leg i (encoder signals `idx[0]` into readings[i, 0:2], load cell `idx[1, :1]` into
    readings[i, 2:3]), then `both[i]` = both valid per strut and `ok[i]` = all of them.

    st, vals: (legs, nodes, ...) the receivers' rows. idx int64 (2, 2) and limits (2, 2, 2):
    the encoder's and the load cell's signal indices and DBC ranges (the load cell's second
    row unused). readings (legs, 3, nodes); times int64 (legs, 2, 2, nodes) and valid bool
    (legs, 2, nodes): the encoder's then the load cell's. served int64 (legs,) ← each leg's
    audit count (`read_rows`'s result, both readers); returns their sum. Reference:
    `StrutEncoder.read` and `StrutForceSensor.read` of each receiver, `numpy.logical_and`, `all`.
    """
    total = 0
    for i in range(st.shape[0]):
        s = read_rows(now_ns, late_ns, st[i], vals[i], idx[0], limits[0], readings[i, 0:2],
                      times[i, 0], valid[i, 0])
        s += read_rows(now_ns, late_ns, st[i], vals[i], idx[1, :1], limits[1, :1],
                       readings[i, 2:3], times[i, 1], valid[i, 1])
        served[i] = s
        total += s
        a = True
        for j in range(valid.shape[2]):
            b = valid[i, 0, j] and valid[i, 1, j]
            both[i, j] = b
            a = a and b
        ok[i] = a
    return total
