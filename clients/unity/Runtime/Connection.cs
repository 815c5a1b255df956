// One user's WebSocket to a pihr server (System.Net.WebSockets.ClientWebSocket): hello on every
// (re)connection, a receive loop, an outbound queue with one sender, and reconnection with
// exponential backoff. Frames are JSON text. Incoming messages are queued and raised by Poll() on
// the caller's thread (Unity: from Update), in the order the server sent them.
using System;
using System.Collections.Concurrent;
using System.IO;
using System.Net.WebSockets;
using System.Security.Cryptography;
using System.Security.Cryptography.X509Certificates;
using System.Text;
using System.Threading;
using System.Threading.Tasks;

namespace Pihr
{
    public enum ConnectionStatus
    {
        Idle,
        Connecting,
        /// <summary>The socket is open and hello is sent.</summary>
        Open,
        /// <summary>Waiting before the next attempt.</summary>
        Backoff,
        /// <summary>Stopped for good: by <see cref="Connection.Stop"/>, or after an error that
        /// another attempt cannot fix (auth, protocol, unknown_session, replaced).</summary>
        Stopped
    }

    public sealed class Connection : IDisposable
    {
        /// <summary>Frames the server refuses (64 KiB); a larger incoming one is a server error.</summary>
        public const int MaxFrameBytes = 64 * 1024;

        private static readonly string[] FatalCodes = { "auth", "protocol", "unknown_session", "replaced" };

        public readonly Uri Url;
        public readonly string User;
        public readonly string Token;
        public readonly string Session;

        public TimeSpan ConnectTimeout = TimeSpan.FromSeconds(5);
        /// <summary>First wait after a lost connection; doubled (<see cref="BackoffFactor"/>) after
        /// every failed attempt up to <see cref="MaxBackoff"/>; back to this once welcomed.</summary>
        public TimeSpan InitialBackoff = TimeSpan.FromSeconds(0.25);
        public TimeSpan MaxBackoff = TimeSpan.FromSeconds(8);
        public double BackoffFactor = 2.0;
        /// <summary>Give up after this many attempts in a row without a welcome (0: never).</summary>
        public int MaxAttempts = 0;
        /// <summary>Raise events right on the receive thread instead of from <see cref="Poll"/>.</summary>
        public bool DispatchOnReceiveThread = false;
        /// <summary>wss:// to a lab server with a self-signed certificate (<c>pihr cert</c>): the SHA-256 of
        /// the one certificate to trust (hex, colons optional), checked in the TLS handshake instead of a CA
        /// and the hostname. A mismatch is fatal (<see cref="FatalError"/> "tls_pin"), never retried.
        /// Needs a runtime whose ClientWebSocket honours Options.RemoteCertificateValidationCallback
        /// (.NET Core 2.1+, .NET 5+); Mono 6.8's ignores it (docs/unity.md).</summary>
        public string TlsFingerprint = null;

        /// <summary>Every server message, in order (raised by <see cref="Poll"/>).</summary>
        public event Action<Message> MessageReceived;
        public event Action<WelcomeMessage> WelcomeReceived;
        public event Action<TaskMessage> TaskReceived;
        public event Action<PlanMessage> PlanReceived;
        public event Action<OffsetMessage> OffsetReceived;
        public event Action<ResetPromptMessage> ResetPromptReceived;
        public event Action<ResetClearMessage> ResetClearReceived;
        public event Action<StateMessage> StateReceived;
        public event Action<SessionDoneMessage> SessionDoneReceived;
        public event Action<ErrorMessage> ErrorReceived;
        /// <summary>A socket opened and hello went out (the count of connections so far).</summary>
        public event Action<int> Connected;
        /// <summary>The socket is gone (why); a reconnection follows unless stopped.</summary>
        public event Action<string> Disconnected;
        /// <summary>A frame that is not a valid protocol message (the text, the reason); ignored.</summary>
        public event Action<string, string> BadFrame;

        private readonly ConcurrentQueue<object> _inbox = new ConcurrentQueue<object>();
        private readonly ManualResetEventSlim _inboxSignal = new ManualResetEventSlim(false);
        private int _sending;
        private readonly object _lock = new object();
        private ConcurrentQueue<string> _outbox = new ConcurrentQueue<string>();
        private SemaphoreSlim _outboxSignal = new SemaphoreSlim(0);
        private ClientWebSocket _socket;
        private CancellationTokenSource _stop;
        private Task _loop;
        private volatile ConnectionStatus _status = ConnectionStatus.Idle;
        private volatile bool _welcomed;
        private volatile string _fatal;
        private int _connections;
        private int _attempts;

        private sealed class Note
        {
            public bool Up;
            public string Reason;
            public int Count;
        }

        public Connection(Uri url, string user, string token, string session = null)
        {
            if (url == null) throw new ArgumentNullException("url");
            if (string.IsNullOrEmpty(user)) throw new ArgumentException("user");
            if (string.IsNullOrEmpty(token)) throw new ArgumentException("token");
            Url = url;
            User = user;
            Token = token;
            Session = session;
        }

        public ConnectionStatus Status { get { return _status; } }

        /// <summary>The socket is open and hello sent: <see cref="Send"/> queues.</summary>
        public bool IsOpen { get { return _status == ConnectionStatus.Open; } }

        /// <summary>The server welcomed this connection.</summary>
        public bool Welcomed { get { return _welcomed && IsOpen; } }

        /// <summary>Connections opened so far (1 + reconnections).</summary>
        public int Connections { get { return _connections; } }

        /// <summary>The error code that stopped the connection for good (null if none).</summary>
        public string FatalError { get { return _fatal; } }

        public void Start()
        {
            if (!string.IsNullOrEmpty(TlsFingerprint))
                NormalizeFingerprint(TlsFingerprint);  // a malformed pin throws here, not on the loop's thread
            lock (_lock)
            {
                if (_loop != null)
                    return;
                _stop = new CancellationTokenSource();
                _status = ConnectionStatus.Connecting;
                CancellationToken token = _stop.Token;
                _loop = Task.Run(() => Run(token));
            }
        }

        /// <summary>
        /// Queue a client message for the open connection. Returns false (and drops it) when no
        /// connection is open: the server sends its plan again on reconnection, so nothing stale is
        /// kept (docs/protocol.md, "Reconnecting"). Throws on numbers the server would refuse.
        /// </summary>
        public bool Send(Message message)
        {
            if (message == null) throw new ArgumentNullException("message");
            if (!message.FromClient) throw new ArgumentException(message.Type + " is not a client message");
            if (message is HelloMessage) throw new ArgumentException("hello is sent by the connection itself");
            Protocol.Validate(message);
            string text = message.ToJson();
            lock (_lock)
            {
                if (_status != ConnectionStatus.Open)
                    return false;
                _outbox.Enqueue(text);
                _outboxSignal.Release();
            }
            return true;
        }

        /// <summary>Raise the queued events on this thread; returns how many.</summary>
        public int Poll(int max = int.MaxValue)
        {
            int n = 0;
            object item;
            while (n < max && _inbox.TryDequeue(out item))
            {
                n++;
                Raise(item);
            }
            return n;
        }

        /// <summary>Block up to <paramref name="timeout"/> for something to <see cref="Poll"/>.</summary>
        public bool Wait(TimeSpan timeout)
        {
            if (!_inbox.IsEmpty)
                return true;
            _inboxSignal.Reset();
            if (!_inbox.IsEmpty)
                return true;
            return _inboxSignal.Wait(timeout) || !_inbox.IsEmpty;
        }

        /// <summary>Drop the current socket without a close, as a crashed client or a lost network
        /// would (reconnects with backoff). For tests and for a client that knows the link is dead.</summary>
        public void Abort()
        {
            ClientWebSocket s = _socket;
            if (s != null)
            {
                try { s.Abort(); } catch (Exception) { }
            }
        }

        /// <summary>Say bye (when open), close, and stop reconnecting. Waits up to <paramref name="timeout"/>.</summary>
        public void Stop(TimeSpan timeout)
        {
            Task loop;
            lock (_lock)
            {
                loop = _loop;
                if (loop == null)
                {
                    _status = ConnectionStatus.Stopped;
                    return;
                }
            }
            DateTime deadline = DateTime.UtcNow + timeout;
            if (IsOpen)
            {
                Send(new ByeMessage());
                while ((!_outbox.IsEmpty || Volatile.Read(ref _sending) > 0) && DateTime.UtcNow < deadline)
                    Thread.Sleep(5);
                ClientWebSocket s = _socket;
                if (s != null)
                {
                    try
                    {
                        TimeSpan left = deadline - DateTime.UtcNow;
                        if (left < TimeSpan.FromMilliseconds(50)) left = TimeSpan.FromMilliseconds(50);
                        using (var cts = new CancellationTokenSource(left))
                            s.CloseOutputAsync(WebSocketCloseStatus.NormalClosure, "bye", cts.Token).Wait(left);
                    }
                    catch (Exception) { }
                }
            }
            _stop.Cancel();
            Abort();
            TimeSpan rest = deadline - DateTime.UtcNow;
            try { loop.Wait(rest > TimeSpan.Zero ? rest : TimeSpan.FromMilliseconds(100)); } catch (Exception) { }
            _status = ConnectionStatus.Stopped;
        }

        public void Dispose()
        {
            Stop(TimeSpan.FromSeconds(2));
        }

        /// <summary>A SHA-256 fingerprint as 64 lowercase hex digits (colons, spaces, "sha256:" dropped).</summary>
        public static string NormalizeFingerprint(string text)
        {
            string t = text.Trim().ToLowerInvariant();
            if (t.StartsWith("sha256:")) t = t.Substring(7);
            var sb = new StringBuilder();
            foreach (char c in t)
            {
                if (c == ':' || char.IsWhiteSpace(c)) continue;
                if (!Uri.IsHexDigit(c)) throw new ArgumentException("not a SHA-256 fingerprint: " + text);
                sb.Append(c);
            }
            if (sb.Length != 64) throw new ArgumentException("not a SHA-256 fingerprint (64 hex digits): " + text);
            return sb.ToString();
        }

        /// <summary>The SHA-256 of a certificate's DER bytes, lowercase hex (what <c>pihr cert</c> prints).</summary>
        public static string Sha256Hex(X509Certificate cert)
        {
            using (var sha = SHA256.Create())
                return BitConverter.ToString(sha.ComputeHash(cert.GetRawCertData())).Replace("-", "").ToLowerInvariant();
        }

        // --- the loop -------------------------------------------------------------------------

        private async Task Run(CancellationToken stop)
        {
            TimeSpan backoff = InitialBackoff;
            var random = new Random();
            while (!stop.IsCancellationRequested && _fatal == null)
            {
                _status = ConnectionStatus.Connecting;
                _welcomed = false;
                _attempts++;
                string reason = "closed";
                var socket = new ClientWebSocket();
                bool pinRefused = false;
                if (!string.IsNullOrEmpty(TlsFingerprint))
                {
                    string want = NormalizeFingerprint(TlsFingerprint);
                    socket.Options.RemoteCertificateValidationCallback = (origin, cert, chain, errors) =>
                    {
                        bool ok = cert != null && Sha256Hex(cert) == want;  // the pin, whatever the CA and name
                        if (!ok) pinRefused = true;
                        return ok;
                    };
                }
                bool opened = false;
                CancellationTokenSource connStop = CancellationTokenSource.CreateLinkedTokenSource(stop);
                Task sender = null;
                try
                {
                    using (var timeout = CancellationTokenSource.CreateLinkedTokenSource(stop))
                    {
                        timeout.CancelAfter(ConnectTimeout);
                        await socket.ConnectAsync(Url, timeout.Token).ConfigureAwait(false);
                    }
                    var outbox = new ConcurrentQueue<string>();
                    var signal = new SemaphoreSlim(0);
                    // hello first, before anything the application queues
                    var hello = new HelloMessage { Session = Session, User = User, Token = Token };
                    await SendText(socket, hello.ToJson(), connStop.Token).ConfigureAwait(false);
                    int count;
                    lock (_lock)
                    {
                        _socket = socket;
                        _outbox = outbox;
                        _outboxSignal = signal;
                        _status = ConnectionStatus.Open;
                        count = ++_connections;
                    }
                    opened = true;
                    Enqueue(new Note { Up = true, Count = count });
                    sender = SendLoop(socket, outbox, signal, connStop.Token);
                    reason = await ReceiveLoop(socket, connStop.Token, () =>
                    {
                        backoff = InitialBackoff;
                        _attempts = 0;
                    }).ConfigureAwait(false);
                }
                catch (OperationCanceledException e)
                {
                    reason = stop.IsCancellationRequested ? "stopped"
                        : (opened ? "connection lost: " + e.Message : "connect timeout");
                }
                catch (Exception e)
                {
                    reason = Describe(e);
                    if (pinRefused)
                    {
                        _fatal = "tls_pin";
                        reason = "the server's certificate is not the pinned one (TlsFingerprint): " + reason;
                        Enqueue(new Note { Up = false, Reason = reason });
                    }
                }
                finally
                {
                    lock (_lock)
                    {
                        if (_status == ConnectionStatus.Open)
                            _status = ConnectionStatus.Backoff;
                        _socket = null;
                        _outbox = new ConcurrentQueue<string>();  // nothing stale goes out on the next one
                    }
                    connStop.Cancel();
                    try { socket.Abort(); } catch (Exception) { }
                    if (sender != null)
                    {
                        try { await sender.ConfigureAwait(false); } catch (Exception) { }
                    }
                    socket.Dispose();
                    connStop.Dispose();
                }
                if (opened)
                    Enqueue(new Note { Up = false, Reason = reason });
                if (stop.IsCancellationRequested || _fatal != null)
                    break;
                if (MaxAttempts > 0 && _attempts >= MaxAttempts)
                {
                    _fatal = "gave_up";
                    Enqueue(new Note { Up = false, Reason = "gave up after " + _attempts + " attempts: " + reason });
                    break;
                }
                _status = ConnectionStatus.Backoff;
                double jitter = 0.9 + 0.2 * random.NextDouble();
                try
                {
                    await Task.Delay(TimeSpan.FromMilliseconds(backoff.TotalMilliseconds * jitter), stop).ConfigureAwait(false);
                }
                catch (OperationCanceledException)
                {
                    break;
                }
                backoff = TimeSpan.FromMilliseconds(Math.Min(MaxBackoff.TotalMilliseconds,
                                                             backoff.TotalMilliseconds * BackoffFactor));
            }
            _status = ConnectionStatus.Stopped;
        }

        private async Task SendLoop(ClientWebSocket socket, ConcurrentQueue<string> outbox, SemaphoreSlim signal,
                                    CancellationToken stop)
        {
            try
            {
                while (!stop.IsCancellationRequested)
                {
                    await signal.WaitAsync(stop).ConfigureAwait(false);
                    string text;
                    while (true)
                    {
                        Interlocked.Increment(ref _sending);
                        try
                        {
                            if (!outbox.TryDequeue(out text))
                                break;
                            await SendText(socket, text, stop).ConfigureAwait(false);
                        }
                        finally
                        {
                            Interlocked.Decrement(ref _sending);
                        }
                    }
                }
            }
            catch (OperationCanceledException) { }
            catch (Exception)
            {
                try { socket.Abort(); } catch (Exception) { }  // the receive loop sees it and reconnects
            }
        }

        private static Task SendText(ClientWebSocket socket, string text, CancellationToken stop)
        {
            byte[] bytes = Encoding.UTF8.GetBytes(text);
            if (bytes.Length > MaxFrameBytes)
                throw new InvalidOperationException("frame of " + bytes.Length + " bytes; the server's limit is " + MaxFrameBytes);
            return socket.SendAsync(new ArraySegment<byte>(bytes), WebSocketMessageType.Text, true, stop);
        }

        private async Task<string> ReceiveLoop(ClientWebSocket socket, CancellationToken stop, Action welcomed)
        {
            var buffer = new byte[16 * 1024];
            var frame = new MemoryStream();
            while (!stop.IsCancellationRequested)
            {
                WebSocketReceiveResult r = await socket.ReceiveAsync(new ArraySegment<byte>(buffer), stop).ConfigureAwait(false);
                if (r.MessageType == WebSocketMessageType.Close)
                {
                    try
                    {
                        if (socket.State == WebSocketState.CloseReceived)
                            await socket.CloseOutputAsync(WebSocketCloseStatus.NormalClosure, "", stop).ConfigureAwait(false);
                    }
                    catch (Exception) { }
                    return "closed by the server (" + r.CloseStatus + " " + r.CloseStatusDescription + ")";
                }
                frame.Write(buffer, 0, r.Count);
                if (frame.Length > 4 * MaxFrameBytes)
                    return "frame too large";
                if (!r.EndOfMessage)
                    continue;
                byte[] bytes = frame.ToArray();
                frame.SetLength(0);
                if (r.MessageType != WebSocketMessageType.Text)
                {
                    Enqueue(new BadFrameItem { Text = "", Reason = "binary frame" });
                    continue;
                }
                string text = Encoding.UTF8.GetString(bytes);
                Message m;
                try
                {
                    m = Protocol.Parse(text);
                }
                catch (ProtocolException e)
                {
                    Enqueue(new BadFrameItem { Text = text, Reason = e.Message });
                    continue;
                }
                if (m is WelcomeMessage)
                {
                    _welcomed = true;
                    welcomed();
                }
                var error = m as ErrorMessage;
                if (error != null && Array.IndexOf(FatalCodes, error.Code) >= 0)
                    _fatal = error.Code;
                Enqueue(m);
                if (_fatal != null)
                    return "error " + _fatal + ": " + (error != null ? error.Message : "");
            }
            return "stopped";
        }

        private sealed class BadFrameItem
        {
            public string Text;
            public string Reason;
        }

        private void Enqueue(object item)
        {
            if (DispatchOnReceiveThread)
            {
                Raise(item);
                return;
            }
            _inbox.Enqueue(item);
            _inboxSignal.Set();
        }

        private void Raise(object item)
        {
            var m = item as Message;
            if (m != null)
            {
                var h = MessageReceived;
                if (h != null) h(m);
                RaiseTyped(m);
                return;
            }
            var note = item as Note;
            if (note != null)
            {
                if (note.Up)
                {
                    var h = Connected;
                    if (h != null) h(note.Count);
                }
                else
                {
                    var h = Disconnected;
                    if (h != null) h(note.Reason);
                }
                return;
            }
            var bad = item as BadFrameItem;
            if (bad != null)
            {
                var h = BadFrame;
                if (h != null) h(bad.Text, bad.Reason);
            }
        }

        private void RaiseTyped(Message m)
        {
            switch (m.Type)
            {
                case "welcome": { var h = WelcomeReceived; if (h != null) h((WelcomeMessage)m); break; }
                case "task": { var h = TaskReceived; if (h != null) h((TaskMessage)m); break; }
                case "plan": { var h = PlanReceived; if (h != null) h((PlanMessage)m); break; }
                case "offset": { var h = OffsetReceived; if (h != null) h((OffsetMessage)m); break; }
                case "reset_prompt": { var h = ResetPromptReceived; if (h != null) h((ResetPromptMessage)m); break; }
                case "reset_clear": { var h = ResetClearReceived; if (h != null) h((ResetClearMessage)m); break; }
                case "state": { var h = StateReceived; if (h != null) h((StateMessage)m); break; }
                case "session_done": { var h = SessionDoneReceived; if (h != null) h((SessionDoneMessage)m); break; }
                case "error": { var h = ErrorReceived; if (h != null) h((ErrorMessage)m); break; }
            }
        }

        private static string Describe(Exception e)
        {
            var agg = e as AggregateException;
            if (agg != null && agg.InnerExceptions.Count == 1)
                e = agg.InnerExceptions[0];
            return e.GetType().Name + ": " + e.Message;
        }
    }
}
