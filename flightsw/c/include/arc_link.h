/* The host program's link to the bridge: a UDP or TCP socket named as pymavlink names its
 * connections.
 *
 *   udpout:HOST:PORT  send to HOST:PORT from an ephemeral port and read the answers there;
 *                     the peer (pymavlink's udpin:) learns this end's address from its first
 *                     datagram, the HEARTBEAT sent at the start
 *   udpin:HOST:PORT   bind HOST:PORT and answer whoever sent the last datagram (nothing goes
 *                     out before the peer has spoken)
 *   tcp:HOST:PORT     connect to a TCP server (pymavlink's tcpin:)
 */
#ifndef ARC_LINK_H
#define ARC_LINK_H

#include <stddef.h>
#include <stdint.h>
#include <sys/socket.h>

enum { ARC_LINK_UDPOUT, ARC_LINK_UDPIN, ARC_LINK_TCP };

typedef struct {
    int fd;
    int kind;
    struct sockaddr_storage peer; /* where datagrams go (UDP) */
    socklen_t peer_len;           /* 0: no peer known yet (udpin before the first datagram) */
    uint32_t write_fails;         /* datagrams or stream writes that did not go out whole */
} arc_link_t;

/* Open the link of a specification; 0 on success, else -1 with a message in err. */
int arc_link_open(arc_link_t *link, const char *spec, char *err, size_t err_len);

/* Read what has arrived, without waiting: the number of bytes (0: nothing yet), or -1 with a
 * message in err when the link failed or, on TCP, the peer closed it. */
long arc_link_read(arc_link_t *link, uint8_t *buf, size_t len, char *err, size_t err_len);

/* Send bytes as one datagram (UDP) or onto the stream (TCP) without waiting; what cannot go
 * out at once is dropped and counted in write_fails, as a full UART buffer loses bytes. */
void arc_link_write(arc_link_t *link, const uint8_t *buf, size_t len);

void arc_link_close(arc_link_t *link);

#endif /* ARC_LINK_H */
