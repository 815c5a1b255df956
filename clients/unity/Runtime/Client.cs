// One user of a pihr session: the connection, the local body warp kept in step with the server's
// frames, the poses sent (to know which real hand each offset answers), and the reset prompt.
// Single-threaded: call Poll() (Unity: every Update) and the Send* methods from one thread.
using System;
using System.Collections.Generic;
using System.Diagnostics;

namespace Pihr
{
    public sealed class Client : IDisposable
    {
        public readonly Connection Connection;
        public readonly BodyWarp Warp = new BodyWarp();
        public readonly string User;

        /// <summary>How many sent poses are remembered (to match offsets to hands).</summary>
        public int PoseHistory = 4096;

        public WelcomeMessage Welcome { get; private set; }
        /// <summary>This user in the welcome's scene (reset point, rest point, start hand).</summary>
        public SceneUser Me { get; private set; }
        public TaskMessage Task { get; private set; }
        public PlanMessage Plan { get; private set; }
        public StateMessage State { get; private set; }
        /// <summary>The session is over: the last <c>session_done</c> (null until one comes).</summary>
        public SessionDoneMessage Done { get; private set; }
        /// <summary>The objects other users carry, inferred from the states (<see cref="CarriedObjectOf"/>).</summary>
        public readonly CarriedObjects Carried = new CarriedObjects();
        /// <summary>A reset prompt is up (shown at <see cref="ResetPoint"/>) until reset_clear.</summary>
        public bool ResetPromptShown { get; private set; }
        public Vec3 ResetPoint { get; private set; }
        public long LastSeq { get; private set; }

        public int PosesSent { get; private set; }
        public int OffsetsReceived { get; private set; }
        public int PlansReceived { get; private set; }
        public int ResetPrompts { get; private set; }
        public int ResetClears { get; private set; }

        public event Action<WelcomeMessage> Welcomed;
        public event Action<TaskMessage> TaskReceived;
        /// <summary>A plan; the flag is true when it is the plan under way sent again (reconnection).</summary>
        public event Action<PlanMessage, bool> PlanReceived;
        /// <summary>An offset and the real hand of the pose it answers (null if forgotten).</summary>
        public event Action<OffsetMessage, Vec3?> OffsetReceived;
        public event Action<Vec3> ResetPrompted;
        public event Action ResetCleared;
        public event Action<StateMessage> StateReceived;
        /// <summary>The session is over (the figures in the message): raised once per ending, not
        /// again for the same session_done sent on a reconnection.</summary>
        public event Action<SessionDoneMessage> SessionDone;
        public event Action<ErrorMessage> ErrorReceived;
        public event Action<int> Connected;
        public event Action<string> Disconnected;
        /// <summary>Every server message, after the client and the warp took it in.</summary>
        public event Action<Message> MessageReceived;

        private readonly Dictionary<long, Vec3> _sent = new Dictionary<long, Vec3>();
        private readonly Queue<long> _sentOrder = new Queue<long>();
        private readonly Stopwatch _clock = Stopwatch.StartNew();

        public Client(string url, string user, string token, string session = null)
            : this(new Connection(new Uri(url), user, token, session)) { }

        public Client(Connection connection)
        {
            Connection = connection;
            User = connection.User;
            connection.MessageReceived += Handle;
            connection.Connected += n => { Carried.Clear(); var h = Connected; if (h != null) h(n); };
            connection.Disconnected += why => { var h = Disconnected; if (h != null) h(why); };
        }

        public void Start() { Connection.Start(); }

        public void Stop(TimeSpan timeout) { Connection.Stop(timeout); }

        public void Dispose() { Connection.Dispose(); }

        /// <summary>Take in what the server sent (raises the events on this thread).</summary>
        public int Poll() { return Connection.Poll(); }

        /// <summary>The local warp's offset for the real hand (table frame).</summary>
        public Vec3 Offset(Vec3 hand) { return Warp.Offset(hand); }

        public Vec3 VirtualHand(Vec3 hand) { return Warp.VirtualHand(hand); }

        /// <summary>The object this user carries (from its plans, <see cref="BodyWarp.CarriedObject"/>;
        /// while holding after an app restart, which has no pick plan, the task's object).</summary>
        public string CarriedObject
        {
            get
            {
                string obj = Warp.CarriedObject;
                if (obj == null && Warp.Stage == WarpStage.Holding && Task != null)  // no pick plan: a restarted app
                    obj = Task.Object;
                return obj;
            }
        }

        /// <summary>The object <paramref name="user"/> carries: this user's exactly, another's as
        /// <see cref="CarriedObjects"/> infers it from the states (null: none, or not known).</summary>
        public string CarriedObjectOf(string user)
        {
            return user == User ? CarriedObject : Carried.Of(user);
        }

        /// <summary>Seconds since this client started (the pose's <c>t</c> by default).</summary>
        public double Clock { get { return _clock.Elapsed.TotalSeconds; } }

        /// <summary>Send the real hand (table frame); returns its seq, or -1 when no connection is open.</summary>
        public long SendPose(Vec3 hand, Dictionary<string, Vec3> props = null, double? t = null)
        {
            long seq = LastSeq + 1;
            var pose = new PoseMessage { Seq = seq, T = t.HasValue ? t.Value : Clock, Hand = hand, Props = props };
            if (!Connection.Send(pose))
                return -1;
            LastSeq = seq;
            PosesSent++;
            _sent[seq] = hand;
            _sentOrder.Enqueue(seq);
            while (_sentOrder.Count > PoseHistory)
                _sent.Remove(_sentOrder.Dequeue());
            return seq;
        }

        /// <summary>The real hand of pose <paramref name="seq"/>, if remembered.</summary>
        public Vec3? SentHand(long seq)
        {
            Vec3 hand;
            return _sent.TryGetValue(seq, out hand) ? hand : (Vec3?)null;
        }

        /// <summary>The hand holds the prop: the warp switches now, the server is told.</summary>
        public bool SendGrabbed()
        {
            Warp.Grabbed();
            return Connection.Send(new GrabbedMessage());
        }

        /// <summary>The prop is down (at <paramref name="position"/> if known).</summary>
        public bool SendPlaced(Vec3? position = null)
        {
            Warp.Placed(position);
            return Connection.Send(new PlacedMessage { Position = position });
        }

        /// <summary>The hand touched the reset point.</summary>
        public bool SendResetDone()
        {
            Warp.ResetDone();
            return Connection.Send(new ResetDoneMessage());
        }

        /// <summary>Free mode: pick an object.</summary>
        public bool SendPick(string obj) { return Connection.Send(new PickMessage { Object = obj }); }

        /// <summary>Free mode: where the held object goes.</summary>
        public bool SendPlace(Vec3 target) { return Connection.Send(new PlaceMessage { Target = target }); }

        /// <summary>Take in one server message as <see cref="Poll"/> does (the events are raised);
        /// for replaying a log, and for tests.</summary>
        public void Handle(Message m)
        {
            if (m == null) throw new ArgumentNullException("m");
            switch (m.Type)
            {
                case "welcome":
                {
                    var w = (WelcomeMessage)m;
                    Welcome = w;
                    Me = w.FindUser(User);
                    var h = Welcomed; if (h != null) h(w);
                    break;
                }
                case "task":
                {
                    Task = (TaskMessage)m;
                    var h = TaskReceived; if (h != null) h(Task);
                    break;
                }
                case "plan":
                {
                    var p = (PlanMessage)m;
                    bool again = Warp.ApplyPlan(p);
                    Plan = p;
                    PlansReceived++;
                    // a plan sent again on reconnection comes without its reset_prompt: the plan says it
                    ResetPromptShown = p.Reset;
                    if (p.Reset)
                        ResetPoint = p.ResetPoint;
                    var h = PlanReceived; if (h != null) h(p, again);
                    break;
                }
                case "offset":
                {
                    var o = (OffsetMessage)m;
                    OffsetsReceived++;
                    Vec3? hand = SentHand(o.Seq);
                    var h = OffsetReceived; if (h != null) h(o, hand);
                    break;
                }
                case "reset_prompt":
                {
                    var r = (ResetPromptMessage)m;
                    ResetPromptShown = true;
                    ResetPoint = r.ResetPoint;
                    ResetPrompts++;
                    var h = ResetPrompted; if (h != null) h(r.ResetPoint);
                    break;
                }
                case "reset_clear":
                {
                    Warp.ApplyResetClear();
                    ResetPromptShown = false;
                    ResetClears++;
                    var h = ResetCleared; if (h != null) h();
                    break;
                }
                case "state":
                {
                    var s = (StateMessage)m;
                    State = s;
                    Warp.ApplyState(s, User);
                    Carried.ApplyState(s, User);
                    var h = StateReceived; if (h != null) h(s);
                    break;
                }
                case "session_done":
                {
                    var d = (SessionDoneMessage)m;
                    bool again = Done != null && Done.ToJson() == d.ToJson();
                    Done = d;
                    var h = SessionDone; if (h != null && !again) h(d);
                    break;
                }
                case "error":
                {
                    var h = ErrorReceived; if (h != null) h((ErrorMessage)m);
                    break;
                }
            }
            var any = MessageReceived;
            if (any != null) any(m);
        }
    }
}
