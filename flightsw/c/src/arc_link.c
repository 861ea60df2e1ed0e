/* UDP and TCP links of the host program; see include/arc_link.h. */
#define _POSIX_C_SOURCE 200809L

#include "arc_link.h"

#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <stdio.h>
#include <string.h>
#include <sys/types.h>
#include <unistd.h>

/* "HOST:PORT" (HOST may be "[v6 address]") into its two parts; 0 on success. */
static int split_host_port(const char *s, char *host, size_t host_len, char *port,
                           size_t port_len)
{
    const char *colon = strrchr(s, ':');
    if (colon == NULL || colon == s || colon[1] == '\0')
        return -1;
    size_t n = (size_t)(colon - s);
    if (n >= 2 && s[0] == '[' && s[n - 1] == ']') {
        s += 1;
        n -= 2;
    }
    if (n >= host_len || strlen(colon + 1) >= port_len)
        return -1;
    memcpy(host, s, n);
    host[n] = '\0';
    strcpy(port, colon + 1);
    for (const char *c = port; *c; c++)
        if (*c < '0' || *c > '9')
            return -1;
    return 0;
}

static int open_socket(arc_link_t *link, const char *host, const char *port, char *err,
                       size_t err_len)
{
    struct addrinfo hints, *res = NULL;
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = link->kind == ARC_LINK_TCP ? SOCK_STREAM : SOCK_DGRAM;
    hints.ai_flags = link->kind == ARC_LINK_UDPIN ? AI_PASSIVE : 0;
    int rc = getaddrinfo(host, port, &hints, &res);
    if (rc != 0) {
        snprintf(err, err_len, "cannot resolve %s:%s: %s", host, port, gai_strerror(rc));
        return -1;
    }
    int fd = -1;
    const char *what = "socket";
    for (struct addrinfo *ai = res; ai != NULL; ai = ai->ai_next) {
        fd = socket(ai->ai_family, ai->ai_socktype, ai->ai_protocol);
        if (fd < 0)
            continue;
        if (link->kind == ARC_LINK_UDPIN) {
            what = "bind";
            if (bind(fd, ai->ai_addr, ai->ai_addrlen) == 0)
                break;
        } else if (link->kind == ARC_LINK_TCP) {
            what = "connect";
            if (connect(fd, ai->ai_addr, ai->ai_addrlen) == 0)
                break;
        } else {
            memcpy(&link->peer, ai->ai_addr, ai->ai_addrlen);
            link->peer_len = (socklen_t)ai->ai_addrlen;
            break;
        }
        rc = errno;
        close(fd);
        fd = -1;
        errno = rc;
    }
    if (fd < 0)
        snprintf(err, err_len, "cannot %s %s:%s: %s", what, host, port, strerror(errno));
    freeaddrinfo(res);
    if (fd < 0)
        return -1;
    int flags = fcntl(fd, F_GETFL);
    if (flags < 0 || fcntl(fd, F_SETFL, flags | O_NONBLOCK) < 0) {
        snprintf(err, err_len, "cannot make the socket non-blocking: %s", strerror(errno));
        close(fd);
        return -1;
    }
    link->fd = fd;
    return 0;
}

int arc_link_open(arc_link_t *link, const char *spec, char *err, size_t err_len)
{
    static const struct {
        const char *prefix;
        int kind;
    } kinds[] = {{"udpout:", ARC_LINK_UDPOUT}, {"udpin:", ARC_LINK_UDPIN},
                 {"tcp:", ARC_LINK_TCP}};
    memset(link, 0, sizeof *link);
    link->fd = -1;
    for (size_t k = 0; k < sizeof kinds / sizeof kinds[0]; k++) {
        size_t n = strlen(kinds[k].prefix);
        if (strncmp(spec, kinds[k].prefix, n) != 0)
            continue;
        char host[256], port[16];
        if (split_host_port(spec + n, host, sizeof host, port, sizeof port) != 0) {
            snprintf(err, err_len, "link %s: expected %sHOST:PORT with a numeric port", spec,
                     kinds[k].prefix);
            return -1;
        }
        link->kind = kinds[k].kind;
        return open_socket(link, host, port, err, err_len);
    }
    snprintf(err, err_len, "link %s: expected udpout:HOST:PORT, udpin:HOST:PORT or "
             "tcp:HOST:PORT", spec);
    return -1;
}

long arc_link_read(arc_link_t *link, uint8_t *buf, size_t len, char *err, size_t err_len)
{
    ssize_t n;
    if (link->kind == ARC_LINK_TCP) {
        n = recv(link->fd, buf, len, 0);
        if (n == 0) {
            snprintf(err, err_len, "the peer closed the TCP link");
            return -1;
        }
    } else {
        struct sockaddr_storage from;
        socklen_t from_len = sizeof from;
        n = recvfrom(link->fd, buf, len, 0, (struct sockaddr *)&from, &from_len);
        if (n > 0 && link->kind == ARC_LINK_UDPIN) { /* answer whoever spoke last */
            memcpy(&link->peer, &from, from_len);
            link->peer_len = from_len;
        }
    }
    if (n >= 0)
        return (long)n;
    if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR)
        return 0;
    if (link->kind != ARC_LINK_TCP && errno == ECONNREFUSED)
        return 0; /* an ICMP answer to a datagram sent before the peer listened */
    snprintf(err, err_len, "reading the link: %s", strerror(errno));
    return -1;
}

void arc_link_write(arc_link_t *link, const uint8_t *buf, size_t len)
{
    ssize_t n;
    if (link->kind == ARC_LINK_TCP) {
        n = send(link->fd, buf, len, MSG_NOSIGNAL);
    } else {
        if (link->peer_len == 0) { /* udpin: nobody to answer yet */
            link->write_fails++;
            return;
        }
        n = sendto(link->fd, buf, len, 0, (const struct sockaddr *)&link->peer,
                   link->peer_len);
    }
    if (n != (ssize_t)len)
        link->write_fails++;
}

void arc_link_close(arc_link_t *link)
{
    if (link->fd >= 0)
        close(link->fd);
    link->fd = -1;
}
