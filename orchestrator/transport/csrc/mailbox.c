/*
 * The memory ordering of a step mailbox (orchestrator/transport/mailbox.py):
 * a seqlock over the message bytes, and the receiver's "sleeping" flag that
 * tells the sender to ring the zenoh doorbell.  Python moves the message
 * bytes between these calls (mmap slices, memcpy); these functions order
 * them on every architecture (C11-style __atomic builtins).
 *
 * Header (int64, little endian): [0] magic, [1] seq, [2] sleeping, [3] size.
 * seq is odd while the sender writes and even between messages: a message is
 * complete when seq is even and unchanged across the copy.
 */
#include <stdint.h>

/* Sender, before writing: seq becomes odd; returns the new value. */
int64_t mb_write_begin(int64_t *seq)
{
    int64_t s = __atomic_load_n(seq, __ATOMIC_RELAXED) + 1;
    __atomic_store_n(seq, s, __ATOMIC_RELAXED);
    __atomic_thread_fence(__ATOMIC_RELEASE); /* seq odd before any data store */
    return s;
}

/* Sender, after writing: seq becomes even; returns the receiver's sleeping
 * flag read after a full fence, so that a receiver that went to sleep before
 * seeing this message is always seen (then the sender rings the doorbell). */
int64_t mb_write_end(int64_t *seq, const int64_t *sleeping)
{
    __atomic_store_n(seq, __atomic_load_n(seq, __ATOMIC_RELAXED) + 1, __ATOMIC_RELEASE);
    __atomic_thread_fence(__ATOMIC_SEQ_CST);
    return __atomic_load_n(sleeping, __ATOMIC_RELAXED);
}

/* Receiver, before copying: the current seq (acquire: the copy after it sees
 * the data of this seq or newer). */
int64_t mb_read_begin(const int64_t *seq) { return __atomic_load_n(seq, __ATOMIC_ACQUIRE); }

/* Receiver, after copying: seq again; the copy is good if it equals the
 * value mb_read_begin returned (and that was even). */
int64_t mb_read_end(const int64_t *seq)
{
    __atomic_thread_fence(__ATOMIC_ACQUIRE);
    return __atomic_load_n(seq, __ATOMIC_RELAXED);
}

/* Receiver, before blocking: set sleeping, then seq after a full fence (the
 * mirror of mb_write_end: one of the two sides sees the other). */
int64_t mb_sleep(int64_t *sleeping, const int64_t *seq)
{
    __atomic_store_n(sleeping, 1, __ATOMIC_RELAXED);
    __atomic_thread_fence(__ATOMIC_SEQ_CST);
    return __atomic_load_n(seq, __ATOMIC_ACQUIRE);
}

/* Receiver, awake again. */
void mb_wake(int64_t *sleeping) { __atomic_store_n(sleeping, 0, __ATOMIC_RELEASE); }

/* Sender, when it wrote nothing after mb_write_begin: seq back to the even
 * value it had (no new message). */
void mb_write_abort(int64_t *seq)
{
    __atomic_store_n(seq, __atomic_load_n(seq, __ATOMIC_RELAXED) - 1, __ATOMIC_RELEASE);
}
